"""Cyton and microcontroller protocol cores: conversions against hand-computed values and the
parsers on hand-made byte streams (no ROS, no pty)."""
import numpy as np
import pytest

from forceband_driver.clock import SampleIndexer
from forceband_driver.cyton import protocol
from forceband_driver.mcu import framing
from forceband_driver.stream import BlockAssembler, SampleRun


def test_microvolts_per_count_matches_hand_computed_values():
    # 4.5 V / gain / (2^23 - 1) * 1e6, computed by hand: 4.5e6 / 8388607 = 0.536441867...
    assert protocol.microvolts_per_count(1) == pytest.approx(0.5364418669, rel=1e-9)
    assert protocol.microvolts_per_count(24) == pytest.approx(0.5364418669 / 24, rel=1e-9)
    counts = np.array([[8388607, -8388608, 1, -1, 0, 1000, -1000, 4194304]])
    microvolts = protocol.counts_to_microvolts(counts, [24] * 8)
    expected = [187500.0, -187500.02235, 0.02235174, -0.02235174, 0.0, 22.35174, -22.35174, 93750.011]
    np.testing.assert_allclose(microvolts[0], expected, rtol=1e-6, atol=1e-6)
    assert protocol.counts_to_microvolts([[1000]], [6])[0, 0] == pytest.approx(89.40697, rel=1e-6)
    with pytest.raises(ValueError, match="gain must be one of"):
        protocol.microvolts_per_count(5)


def test_24bit_twos_complement_decoding_of_hand_made_packet():
    channel_bytes = bytes.fromhex("7fffff 800000 ffffff 000001 000000 00ff00 fffc18 123456")
    packet = bytes([0xA0, 7]) + channel_bytes + bytes(6) + bytes([0xC0])
    counts = protocol.decode_channels(np.frombuffer(packet, dtype=np.uint8).reshape(1, -1))
    assert counts.tolist() == [[8388607, -8388608, -1, 1, 0, 65280, -1000, 0x123456]]


def test_encode_decode_round_trip_and_accelerometer():
    counts = np.array([-8388608, -5, 0, 5, 100000, -100000, 8388607, 42])
    packet = protocol.encode_packet(300, counts, accel_counts=[8000, -16, 3])
    assert len(packet) == protocol.PACKET_SIZE and packet[1] == 300 % 256
    array = np.frombuffer(packet, dtype=np.uint8).reshape(1, -1)
    assert protocol.decode_channels(array)[0].tolist() == counts.tolist()
    assert protocol.decode_accel(array)[0].tolist() == [8000, -16, 3]


def test_channel_settings_command_format():
    assert protocol.channel_settings_command(1, 24) == b"x1060110X"
    assert protocol.channel_settings_command(9, 8, power_down=True) == b"xQ140110X"
    assert protocol.channel_settings_command(16, 1) == b"xI000110X"


def test_parser_resynchronises_after_garbage_and_truncated_packets():
    good = [protocol.encode_packet(n, np.full(8, n * 1000)) for n in range(6)]
    stream = (b"\x01\xA0\xC0garbage" + good[0] + good[1][:17] + good[2] + b"\xA0" * 3 + good[3]
              + good[4] + good[5][:10])
    parser = protocol.PacketParser()
    packets = np.concatenate([parser.feed(stream[k:k + 7]) for k in range(0, len(stream), 7)])
    assert packets[:, 1].tolist() == [0, 2, 3, 4]
    assert protocol.decode_channels(packets)[:, 0].tolist() == [0, 2000, 3000, 4000]
    assert parser.garbage_bytes > 0
    rest = parser.feed(good[5][10:])
    assert rest[:, 1].tolist() == [5]


def test_daisy_pairing_joins_even_daisy_and_odd_board_halves_and_drops_orphans():
    counters = np.array([0, 1, 2, 3, 5, 6, 7, 8])               # packet 4 lost: its partner 5 is orphaned
    counts = np.stack([np.full(8, c) for c in counters])
    pairer = protocol.DaisyPairer()
    pair_counters, rows = pairer.pair(counters, counts)
    assert pair_counters.tolist() == [0, 1, 3]
    assert rows[0, :8].tolist() == [1] * 8 and rows[0, 8:].tolist() == [0] * 8   # channels 1..8 from odd
    assert pairer.unpaired == 1
    pair_counters, _ = pairer.pair(np.array([9]), np.full((1, 8), 9))
    assert pair_counters.tolist() == [4]


def test_mcu_frames_checksum_and_resync():
    frames = [framing.encode_frame(65534 + n, framing.IMU_PAYLOAD, [n, -n, 4096, 1, 2, -3]) for n in range(4)]
    corrupted = bytearray(frames[1])
    corrupted[6] ^= 0x40
    parser = framing.FrameParser(framing.IMU_PAYLOAD)
    seq, values = parser.feed(b"\x55\x55\xAA\x00" + frames[0] + bytes(corrupted) + frames[2][:9])
    seq2, values2 = parser.feed(frames[2][9:] + frames[3])
    assert seq.tolist() + seq2.tolist() == [65534, 0, 1]
    assert values[0].tolist() == [0, 0, 4096, 1, 2, -3] and values2[1].tolist() == [3, -3, 4096, 1, 2, -3]
    accel, gyro = framing.imu_counts_to_si(np.array([[0, 0, 4096, 328, 0, 0]]))
    assert accel[0, 2] == pytest.approx(9.80665) and gyro[0, 0] == pytest.approx(np.deg2rad(10.0))


def test_indexer_counts_wraps_and_gaps():
    indexer = SampleIndexer(250.0, 256)
    indices = [indexer.index_of(c, 0) for c in [254, 255, 0, 3, 4]]
    assert indices == [0, 1, 2, 5, 6] and indexer.dropped == 2


def test_indexer_accounts_an_outage_from_host_time():
    indexer = SampleIndexer(250.0, 256)
    for c in range(10):
        indexer.index_of(c, c * 4_000_000)
    indexer.reconnected(last_sample_ns=9 * 4_000_000)
    # the device restarts its counter; it comes back 2 s (500 samples) after the last one
    assert indexer.index_of(0, 9 * 4_000_000 + 2_000_000_000) == 9 + 500
    assert indexer.dropped == 499


def test_block_assembler_closes_blocks_at_gaps():
    assembler = BlockAssembler(4, 250.0)
    blocks = assembler.add(SampleRun(0, 0, np.arange(6.0)[:, None]))
    blocks += assembler.add(SampleRun(10, 40_000_000, np.arange(5.0)[:, None]))
    assert [(b.first_index, b.num_samples) for b in blocks] == [(0, 4), (4, 2), (10, 4)]
    assert blocks[2].first_stamp_ns == 40_000_000
