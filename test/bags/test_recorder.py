"""The recorder core on real files: errors that say what to do, gap reports, full disks, killed writers."""
import json
import subprocess
import sys
import textwrap

import pytest

from forceband_bags.dataset import custom_data, read_session
from forceband_bags.recorder import BagRecorder, RecorderError
from forceband_bags.repair import damage_reason, repair
from forceband_bags.session import CUSTOM_DATA_KEY, SessionMetadata, SessionMetadataError


def test_refuses_existing_missing_and_unwritable_directories(tmp_path):
    session = SessionMetadata()
    (tmp_path / "taken").mkdir()
    with pytest.raises(RecorderError, match="exists already"):
        BagRecorder(tmp_path / "taken", session).open()
    with pytest.raises(RecorderError, match="does not exist"):
        BagRecorder(tmp_path / "no" / "such" / "bag", session).open()
    with pytest.raises(RecorderError, match="not writable"):
        BagRecorder("/sys/forceband_bag", session).open()
    with pytest.raises(RecorderError, match="storage"):
        BagRecorder(tmp_path / "x", session, storage="rosbag1")


def test_session_metadata_is_validated():
    with pytest.raises(SessionMetadataError, match="session_kind"):
        SessionMetadata(session_kind="holiday")
    with pytest.raises(SessionMetadataError, match="object_weight_kg"):
        SessionMetadata(object_weight_kg=float("nan"))
    with pytest.raises(SessionMetadataError, match="unknown"):
        SessionMetadata.from_mapping({"user": "x"})
    meta = SessionMetadata(user_id="user07", object_name="mug", object_weight_kg=0.3, notes="left hand")
    assert SessionMetadata.from_json(meta.to_json()) == meta


def test_gaps_and_counts_are_reported_and_stored(tmp_path, bags):
    recorder = bags.write_bag(tmp_path / "bag", n=500, block=25, drop_blocks=(3, 4, 10))
    report = recorder.report()
    assert report["/forceband/emg"]["count"] == 17
    assert [(g["expected"], g["received"]) for g in report["/forceband/emg"]["gaps"]] == [(75, 125), (250, 275)]
    assert report["/forceband/fingertip_force"]["gaps"] == [] and report["/forceband/imu"]["count"] == 500
    stored = json.loads(custom_data(tmp_path / "bag")["forceband.recording"])
    assert stored["/forceband/emg"]["gaps"] == report["/forceband/emg"]["gaps"]
    assert json.loads(custom_data(tmp_path / "bag")[CUSTOM_DATA_KEY])["session_kind"] == "calibration"


def test_sqlite3_storage(tmp_path, bags):
    bags.write_bag(tmp_path / "bag", n=300, storage="sqlite3")
    assert next((tmp_path / "bag").glob("*.db3"))
    assert read_session(tmp_path / "bag").valid.all()


FULL_DISK_SCRIPT = textwrap.dedent("""
    import resource, signal, sys
    import numpy as np
    from forceband_bags import messages
    from forceband_bags.recorder import BagRecorder, RecorderError
    from forceband_bags.session import SessionMetadata
    from forceband_bags.typestore import EMG_TYPE
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (2_000_000, 2_000_000))
    recorder = BagRecorder(sys.argv[1], SessionMetadata(user_id="user05"), flush_period_s=1e-9).open()
    recorder.add_topic("/forceband/emg", EMG_TYPE)
    block = np.zeros((250, 8), np.float32)
    try:
        for i in range(10_000):
            recorder.write("/forceband/emg", i, messages.encode_emg_block(i, i * 250, "ABCDEFGH", block, 250.0))
    except RecorderError as error:
        print(error)
        sys.exit(3)
""")


def test_full_disk_is_a_clear_error_and_the_flushed_part_survives(tmp_path):
    """RLIMIT_FSIZE makes writes fail like a full disk does (EFBIG instead of ENOSPC)."""
    result = subprocess.run([sys.executable, "-c", FULL_DISK_SCRIPT, str(tmp_path / "bag")], capture_output=True,
                            text=True, timeout=60)
    assert result.returncode == 3, result.stderr
    assert "size limit" in result.stdout and "forceband bag repair" in result.stdout
    assert "Traceback" not in result.stdout + result.stderr
    assert damage_reason(tmp_path / "bag")
    counts = repair(tmp_path / "bag")["counts"]
    assert counts["/forceband/emg"] > 10
    session = read_session(tmp_path / "bag")
    assert session.metadata["user_id"] == "user05"
    assert session.emg_first_sample_index == 0 and session.num_samples == counts["/forceband/emg"] * 250


def test_unclosed_sqlite3_bag_is_repaired(tmp_path, bags):
    bags.write_bag(tmp_path / "bag", n=300, storage="sqlite3", close=False, flush_period_s=1e-9)
    assert "metadata.yaml" in damage_reason(tmp_path / "bag")
    result = repair(tmp_path / "bag", keep_damaged=False)
    assert result["counts"]["/forceband/imu"] == 300 and not (tmp_path / "bag.damaged").exists()
    session = read_session(tmp_path / "bag")
    assert session.valid.all() and session.num_samples == 300 and session.metadata["user_id"] == "user01"
