"""The vectorised message codecs and the chunk-by-chunk MCAP index reader, checked against the typestore
and rosbags' own iteration on real bags on disk."""
import numpy as np
import pytest
from rosbags.rosbag2 import Reader

from forceband_bags import mcap_index, messages
from forceband_bags.typestore import EMG_TYPE, FINGER_FORCES_TYPE, IMU_TYPE, forceband_typestore
from forceband_driver.schema import TOPIC_EMG, TOPIC_IMU


def _typestore_force_block(stamp_ns, first, forces, rate, frame_id=""):
    store = forceband_typestore()
    types = store.types
    sec, nanosec = messages.split_stamp(stamp_ns)
    message = types[FINGER_FORCES_TYPE](
        header=types["std_msgs/msg/Header"](stamp=types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec),
                                            frame_id=frame_id),
        sample_rate=float(rate), first_sample_index=int(first), num_samples=forces.shape[0],
        force=np.asarray(forces, np.float32).reshape(-1))
    return bytes(store.serialize_cdr(message, FINGER_FORCES_TYPE))


@pytest.mark.parametrize("frame_id", ["", "a", "forceband_emg2force"])
@pytest.mark.parametrize("samples", [1, 10, 7])
def test_batched_force_encoder_writes_the_typestore_bytes(frame_id, samples):
    rng = np.random.default_rng(samples)
    blocks = 6
    forces = rng.normal(size=(blocks, samples, 5)).astype(np.float32)
    stamps = 1_767_225_599_998_000_000 + np.arange(blocks) * 40_000_000 + rng.integers(0, 10**9, blocks)
    firsts = 2**33 + np.arange(blocks) * samples
    encoded = messages.encode_force_blocks(stamps, firsts, forces, 250.0, frame_id)
    for k in range(blocks):
        expected = _typestore_force_block(stamps[k], firsts[k], forces[k], 250.0, frame_id)
        assert encoded[k] == expected
        assert messages.encode_force_block(stamps[k], firsts[k], forces[k], 250.0, frame_id) == expected
    table = np.frombuffer(b"".join(encoded), np.uint8).reshape(blocks, -1)
    got_stamps, got_firsts, rate, got_forces, names = messages.decode_block_table(table, FINGER_FORCES_TYPE)
    assert got_stamps.tolist() == stamps.tolist() and got_firsts.tolist() == firsts.tolist()
    assert rate == 250.0 and names is None
    np.testing.assert_array_equal(got_forces, forces)


def test_block_table_refuses_rows_that_differ_in_more_than_stamp_index_and_samples():
    forces = np.ones((2, 10, 5), np.float32)
    rows = messages.encode_force_blocks([0, 1], [0, 10], forces, 250.0)
    other_rate = messages.encode_force_block(2, 20, forces[0], 500.0)
    table = np.frombuffer(b"".join(rows + [other_rate]), np.uint8).reshape(3, -1)
    assert messages.decode_block_table(table, FINGER_FORCES_TYPE) is None
    decoded = messages.decode_blocks(rows + [other_rate], FINGER_FORCES_TYPE)
    assert [d[2] for d in decoded] == [250.0, 250.0, 500.0]


def test_imu_table_decoder_matches_the_per_message_path(bags):
    _, imu, _ = bags.known_signals(30)
    raw = messages.encode_imu_samples(bags.START_NS + np.arange(30) * bags.PERIOD_NS, imu[:, :3], imu[:, 3:6],
                                      imu[:, 6:])
    stamps, values = messages.decode_imu_table(np.frombuffer(b"".join(raw), np.uint8).reshape(30, -1))
    slow_stamps, slow_values = messages._decode_imu_slow(raw)
    assert stamps.tolist() == slow_stamps.tolist()
    np.testing.assert_array_equal(values, slow_values)
    big_endian = forceband_typestore().serialize_cdr(forceband_typestore().deserialize_cdr(raw[0], IMU_TYPE),
                                                     IMU_TYPE, little_endian=False)
    assert messages.decode_imu_table(np.frombuffer(bytes(big_endian), np.uint8)[None]) is None


def test_indexed_chunks_give_every_message_of_rosbags_iteration_in_log_order(tmp_path, bags):
    bags.write_bag(tmp_path / "bag", n=3000, video_fps=30.0, drop_blocks=(7,), flush_period_s=0.5)
    path = next((tmp_path / "bag").glob("*.mcap"))
    chunks = list(mcap_index.indexed_chunks(path, {TOPIC_EMG, TOPIC_IMU}))
    assert len(chunks) > 1, "the bag should span several chunks"
    with Reader(tmp_path / "bag") as reader:
        wanted = [c for c in reader.connections if c.topic in (TOPIC_EMG, TOPIC_IMU)]
        slow = {}
        for connection, log_time, data in reader.messages(wanted):
            slow.setdefault(connection.topic, []).append((log_time, bytes(data)))
    for topic in (TOPIC_EMG, TOPIC_IMU):
        fast = [(t, m) for chunk in chunks if topic in chunk
                for t, m in zip(chunk[topic].log_times.tolist(), chunk[topic].messages())]
        assert fast == slow[topic], topic
        tables = [chunk[topic].table() for chunk in chunks if topic in chunk]
        assert all(t is not None for t in tables)
        assert [row.tobytes() for t in tables for row in t] == [m for _, m in slow[topic]]
    emg = np.concatenate([messages.decode_block_table(chunk[TOPIC_EMG].table(), EMG_TYPE)[3] for chunk in chunks])
    assert emg.shape[0] == len(slow[TOPIC_EMG])


def test_indexed_chunks_is_none_for_a_file_without_a_summary(tmp_path, bags):
    bags.write_bag(tmp_path / "bag", n=500, close=False)
    path = next((tmp_path / "bag").glob("*.mcap"))
    assert mcap_index.indexed_chunks(path, {TOPIC_EMG}) is None


def test_appended_channel_keeps_the_original_bytes_and_iterates_in_log_order(tmp_path, bags):
    import shutil

    from mcap.reader import make_reader

    from forceband_bags.mcap_append import MessageAppender, data_end_offset

    bags.write_bag(tmp_path / "bag", n=3000, flush_period_s=0.5)
    source = next((tmp_path / "bag").glob("*.mcap"))
    target = tmp_path / "appended.mcap"
    appender = MessageAppender(source, tmp_path / "tail", "/extra", "std_msgs/msg/String", "ros2msg",
                               b"string data", "cdr", {"offered_qos_profiles": "[]"})
    stamps = bags.START_NS + np.arange(0, 3000, 10, dtype=np.int64) * bags.PERIOD_NS + 5
    payloads = np.tile(np.frombuffer(b"\x00\x01\x00\x00\x02\x00\x00\x00x\x00", np.uint8), (stamps.size, 1))
    appender.add_messages(stamps, payloads)
    shutil.copyfile(source, target)
    appender.finish(target)

    with source.open("rb") as stream:
        kept = data_end_offset(stream)
    assert target.read_bytes()[:kept] == source.read_bytes()[:kept]
    assert not (tmp_path / "tail").exists()
    with Reader(source) as reader:
        original = [(c.topic, t, bytes(m)) for c, t, m in reader.messages()]
    with Reader(target) as reader:
        merged = [(c.topic, t, bytes(m)) for c, t, m in reader.messages()]
        assert {c.topic: c.msgcount for c in reader.connections}["/extra"] == stamps.size
    assert [m for m in merged if m[0] != "/extra"] == original
    assert [t for _, t, _ in merged] == sorted(t for _, t, _ in merged)
    assert [(t, m) for topic, t, m in merged if topic == "/extra"] == [(int(t), payloads[0].tobytes()) for t in stamps]
    with target.open("rb") as stream:
        assert sum(1 for _ in make_reader(stream).iter_messages()) == len(merged)


def test_appending_to_an_unfinished_mcap_is_refused(tmp_path, bags):
    from forceband_bags.mcap_append import AppendError, MessageAppender

    bags.write_bag(tmp_path / "bag", n=500, close=False)
    with pytest.raises(AppendError, match="cannot be extended"):
        MessageAppender(next((tmp_path / "bag").glob("*.mcap")), tmp_path / "tail", "/extra", "std_msgs/msg/String",
                        "ros2msg", b"string data", "cdr", {})
    assert not (tmp_path / "tail").exists()
