"""The robot-side `forceband` subcommands as a user runs them (subprocesses)."""
import pathlib
import subprocess
import sys

import pytest

CLI = [sys.executable, "-m", "forceband_driver.forceband_cli"]


def test_help_lists_the_robot_commands():
    completed = subprocess.run(CLI + ["--help"], capture_output=True, text=True, timeout=60)
    assert completed.returncode == 0
    for command in ("sim-eval", "emulate-gripper", "ur5-node"):
        assert command in completed.stdout


def test_node_with_a_bad_parameter_exits_with_the_reason():
    completed = subprocess.run(CLI + ["ur5-node", "force_controller_node", "-p", "max_force_n:=3.0"],
                               capture_output=True, text=True, timeout=60)
    assert completed.returncode == 2
    assert "max_force_n (3.0) - force_margin_n (2.0) must exceed pregrasp_force_n (5.0)" in completed.stderr
    assert "Traceback" not in completed.stderr


@pytest.mark.parametrize("executable, override, reason", [
    ("gripper_node", "modbus_slave_id:=0", "modbus_slave_id=0 rejected: modbus_slave_id must be 1..247"),
    ("arm_node", "rate_hz:=5", "rate_hz=5.0 rejected: rate_hz must be within 10..500 Hz"),
    ("plan_player_node", "plan:=fly", "plan='fly' rejected: plan must be one of"),
])
def test_node_executables_exit_2_with_the_reason_for_a_bad_parameter(executable, override, reason):
    completed = subprocess.run([str(pathlib.Path(sys.executable).parent / executable), "--ros-args", "-p", override],
                               capture_output=True, text=True, timeout=60)
    assert completed.returncode == 2 and reason in completed.stderr, completed.stderr
    assert "Traceback" not in completed.stderr


def test_arm_node_rtde_backend_without_a_robot_explains():
    completed = subprocess.run(CLI + ["ur5-node", "arm_node", "-p", "backend:=rtde", "-p", "robot_ip:=127.0.0.1"],
                               capture_output=True, text=True, timeout=60)
    assert completed.returncode == 2
    assert "cannot connect to the UR controller at 127.0.0.1" in completed.stderr
    assert "Traceback" not in completed.stderr


def test_robot_sim_runs_the_node_graph_through_a_pick_squeeze_place():
    completed = subprocess.run(CLI + ["robot-sim", "--object", "face_wash", "--timeout", "90"],
                               capture_output=True, text=True, timeout=150)
    assert completed.returncode == 0, completed.stdout[-2000:] + completed.stderr[-2000:]
    assert "stale" not in completed.stdout, "the controller gets every fingertip force in time (latest-value QoS)"
    assert "PRE_GRASP paused=1" in completed.stdout and "TRACKING  paused=0" in completed.stdout
    peaks = dict(item.strip().rsplit(" ", 2)[:2] for item in
                 completed.stdout.split("peak measured grip force per stage:")[1].strip().split(","))
    assert float(peaks["squeeze"]) > float(peaks["pick"]) + 3.0, "a squeeze clearly above the hold force"
