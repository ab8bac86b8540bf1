"""`forceband emulate` and `forceband demo` as a user runs them: real processes, real ptys, real topics."""
import os
import pathlib
import signal
import subprocess
import sys
import time

import numpy as np

from forceband_driver.mcu import framing
from forceband_driver.mcu.session import McuSession, decode_imu
from forceband_driver.serial_link import SerialLink

FORCEBAND = [sys.executable, "-m", "forceband_driver.forceband_cli"]


def test_emulate_command_serves_a_device_until_interrupted(tmp_path):
    link = tmp_path / "imu"
    process = subprocess.Popen(FORCEBAND + ["emulate", "imu", "--link", str(link), "--user", "1"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 30
        while not link.is_symlink() and time.monotonic() < deadline:
            time.sleep(0.1)
        runs = []
        session = McuSession(framing.IMU_DEVICE, framing.IMU_PAYLOAD, decode_imu, runs.extend)
        serial_link = SerialLink(str(link), framing.BAUD_RATE, session, name="IMU board")
        serial_link.open()
        serial_link.set_streaming(True)
        while sum(r.num_samples for r in runs) < 100 and time.monotonic() < deadline:
            time.sleep(0.05)
        serial_link.close()
        accel = np.concatenate([r.values for r in runs])[:, :3]
        assert len(accel) >= 100 and 8.0 < np.median(np.linalg.norm(accel, axis=1)) < 11.5   # gravity
    finally:
        process.send_signal(signal.SIGINT)
        stdout, stderr = process.communicate(timeout=10)
    assert process.returncode == 0, stderr
    assert "emulated imu" in stdout and "Traceback" not in stderr
    assert not link.exists() and not link.is_symlink()


def test_emulate_rejects_bad_options_without_a_traceback(tmp_path):
    result = subprocess.run(FORCEBAND + ["emulate", "imu", "--link", str(tmp_path / "x"), "--drop-rate", "2"],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and "drop_rate must be in [0, 1)" in result.stderr
    assert "Traceback" not in result.stderr


def test_demo_runs_non_interactively_and_reports_every_stream():
    env = dict(os.environ)
    result = subprocess.run(FORCEBAND + ["demo", "--duration", "10"], capture_output=True, text=True,
                            timeout=90, env=env, stdin=subprocess.DEVNULL)
    assert result.returncode == 0, result.stderr[-2000:]
    lines = result.stdout.splitlines()
    assert any(line.startswith("t=") and "rms uV" in line for line in lines)
    summary = next(line for line in lines if line.startswith("received:"))
    counts = [int(word) for word in summary.replace("(", " ").split() if word.isdigit()]
    emg, emg_lost, imu, imu_lost, force, force_lost = counts
    assert min(emg, imu, force) > 100 and emg_lost == imu_lost == force_lost == 0
    assert "Traceback" not in result.stderr


def test_driver_executable_exits_2_with_the_reason_for_each_bad_parameter():
    """autostart (the default) with parameters it cannot configure with: the process ends, it does not
    sit unconfigured reporting errors."""
    cyton_node = pathlib.Path(sys.executable).parent / "cyton_node"
    result = subprocess.run([str(cyton_node), "--ros-args", "-p", "gain:=high", "-p", "port:=''"],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2, result.stderr
    assert "gain='high' rejected: it must be an integer" in result.stderr
    assert "port='' rejected: set it to the serial device, e.g. port:=/dev/ttyUSB0" in result.stderr
    assert "Traceback" not in result.stderr
