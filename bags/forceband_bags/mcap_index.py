"""Fast path for reading whole topics out of an indexed MCAP file.

rosbags yields one message at a time through BytesIO records and a time-ordered heap merge, which is
most of the reader's time at 250 IMU messages per second. An MCAP file with a summary carries, per
chunk, a message index (log time, offset) per channel; with it every message of the wanted topics is
cut out of the decompressed chunk by offset. The summary is parsed by rosbags' own McapReader; files
without a summary or message indexes return None and the caller uses rosbags' normal iteration.
"""
import pathlib

import numpy as np
from rosbags.rosbag2.errors import ReaderError
from rosbags.rosbag2.storage_mcap import McapReader, decompress

MESSAGE_INDEX_OPCODE = 0x07
MESSAGE_RECORD_HEADER = 1 + 8 + 2 + 4 + 8 + 8
"""opcode, record length, channel id, sequence, log time, publish time — then the CDR payload."""


def read_topics(path: pathlib.Path, topics):
    """{topic: (msgtype, [CDR bytes in file order])} for the wanted topics, or None when the file has no
    usable index."""
    reader = McapReader(path)
    try:
        reader.open()
    except ReaderError:
        return None
    try:
        if not reader.chunks or reader.bio is None:
            return None
        wanted = {cid: channel for cid, channel in reader.channels.items() if channel.topic in topics}
        result = {channel.topic: (channel.schema, []) for channel in wanted.values()}
        stream = reader.bio
        for chunk in sorted(reader.chunks, key=lambda c: c.chunk_start_offset):
            if not chunk.message_index_offsets:
                return None                         # a writer that leaves out message indexes
            channels = [cid for cid in chunk.message_index_offsets if cid in wanted]
            if not channels:
                continue
            records = _chunk_records(stream, chunk)
            for cid in channels:
                offsets = _message_offsets(stream, chunk.message_index_offsets[cid])
                if offsets is None:
                    return None
                result[wanted[cid].topic][1].extend(_payloads(records, offsets))
        return result
    finally:
        reader.close()


def _chunk_records(stream, chunk) -> bytes:
    """The decompressed records of a chunk (layout as in rosbags' own chunk reader)."""
    stream.seek(chunk.chunk_start_offset + 9 + 24)
    crc = int.from_bytes(stream.read(4), "little")
    stream.seek(chunk.chunk_start_offset + 9 + 40 + len(chunk.compression))
    compressed = stream.read(chunk.compressed_size)
    return decompress(compressed, chunk.compression, chunk.uncompressed_size, crc)


def _message_offsets(stream, index_offset: int):
    """Offsets (into the chunk's records) of one channel's messages, from its MessageIndex record."""
    stream.seek(index_offset)
    head = stream.read(1 + 8 + 2 + 4)
    if len(head) < 15 or head[0] != MESSAGE_INDEX_OPCODE:
        return None
    entries_length = int.from_bytes(head[11:15], "little")
    entries = np.frombuffer(stream.read(entries_length), dtype="<u8").reshape(-1, 2)
    return entries[:, 1].astype(np.int64)


def _payloads(records: bytes, offsets: np.ndarray) -> list:
    view = np.frombuffer(records, dtype=np.uint8)
    lengths = view[(offsets[:, None] + 1 + np.arange(8))].copy().view("<u8")[:, 0].astype(np.int64)
    starts = offsets + MESSAGE_RECORD_HEADER
    stops = offsets + 9 + lengths
    if (view[offsets] != 0x05).any() or (stops > len(records)).any():
        raise ReaderError("MCAP message index points outside the chunk's message records")
    return [records[a:b] for a, b in zip(starts.tolist(), stops.tolist())]
