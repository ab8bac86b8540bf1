"""Fast path for reading whole topics out of an indexed MCAP file.

rosbags yields one message at a time through BytesIO records and a time-ordered heap merge, which is
most of the reader's time at 250 IMU messages per second. An MCAP file with a summary carries, per
chunk, a message index (log time, offset) per channel; with it every message of the wanted topics is
cut out of the decompressed chunk by offset. The summary is parsed by rosbags' own McapReader; files
without a summary or message indexes return None and the caller uses rosbags' normal iteration.
`indexed_chunks` gives the same messages one chunk at a time (bounded memory for long recordings), as
numpy views that equal-length messages turn into one (n, size) table without a bytes object each.
"""
import pathlib
from dataclasses import dataclass

import numpy as np
from rosbags.rosbag2.errors import ReaderError
from rosbags.rosbag2.storage_mcap import McapReader, decompress

MESSAGE_INDEX_OPCODE = 0x07
MESSAGE_RECORD_HEADER = 1 + 8 + 2 + 4 + 8 + 8
"""opcode, record length, channel id, sequence, log time, publish time — then the CDR payload."""


def read_topics(paths, topics):
    """{topic: (msgtype, [CDR bytes in log-time order])} for the wanted topics from the files of one bag
    in their metadata order (a split recording continues each topic from one file to the next), or None
    when a file has no usable index (see indexed_chunks) or a topic goes back in time from one file to
    the next, or changes type (then a merge by time is needed: use rosbags' iteration)."""
    result, latest = {}, {}
    for path in paths:
        opened = _open_indexed(path, topics)
        if opened is None:
            return None
        reader, chunks, wanted = opened
        if any(result.setdefault(topic, (reader.channels[cid].schema, []))[0] != reader.channels[cid].schema
               for cid, topic in wanted.items()):
            reader.close()
            return None
        for found in _chunk_generator(reader, chunks, wanted):
            for topic, messages in found.items():
                if not len(messages):
                    continue
                if messages.log_times[0] < latest.get(topic, 0):
                    return None   # dropping the generator closes the file
                latest[topic] = int(messages.log_times[-1])
                result[topic][1].extend(messages.messages())
    return result


def _chunk_records(stream, chunk) -> bytes:
    """The decompressed records of a chunk (layout as in rosbags' own chunk reader)."""
    stream.seek(chunk.chunk_start_offset + 9 + 24)
    crc = int.from_bytes(stream.read(4), "little")
    stream.seek(chunk.chunk_start_offset + 9 + 40 + len(chunk.compression))
    compressed = stream.read(chunk.compressed_size)
    return decompress(compressed, chunk.compression, chunk.uncompressed_size, crc)


def _message_entries(stream, index_offset: int):
    """(log time, offset into the chunk's records) of one channel's messages, from its MessageIndex
    record, as a (n, 2) uint64 array; None when the record is not there."""
    stream.seek(index_offset)
    head = stream.read(1 + 8 + 2 + 4)
    if len(head) < 15 or head[0] != MESSAGE_INDEX_OPCODE:
        return None
    entries_length = int.from_bytes(head[11:15], "little")
    return np.frombuffer(stream.read(entries_length), dtype="<u8").reshape(-1, 2)


def _payload_spans(view: np.ndarray, offsets: np.ndarray):
    """(starts, stops) of the CDR payloads of the Message records at `offsets` in the chunk's records."""
    if (offsets + MESSAGE_RECORD_HEADER > view.size).any():
        raise ReaderError("MCAP message index points outside the chunk's message records")
    lengths = view[(offsets[:, None] + 1 + np.arange(8))].copy().view("<u8")[:, 0].astype(np.int64)
    starts = offsets + MESSAGE_RECORD_HEADER
    stops = offsets + 9 + lengths
    if (view[offsets] != 0x05).any() or (stops > view.size).any():
        raise ReaderError("MCAP message index points outside the chunk's message records")
    return starts, stops


@dataclass
class ChunkMessages:
    """One topic's messages inside one decompressed chunk, in log-time order."""

    records: np.ndarray   # the chunk's decompressed records (uint8)
    starts: np.ndarray    # payload start of each message in records
    stops: np.ndarray     # payload end
    log_times: np.ndarray

    def __len__(self) -> int:
        return self.starts.size

    def table(self):
        """(n, size) uint8 rows when every payload has the same length, else None."""
        sizes = self.stops - self.starts
        if not sizes.size or (sizes != sizes[0]).any():
            return None
        rows = np.lib.stride_tricks.sliding_window_view(self.records, int(sizes[0]))
        return rows[self.starts]

    def messages(self) -> list:
        data = memoryview(self.records)
        return [bytes(data[a:b]) for a, b in zip(self.starts.tolist(), self.stops.tolist())]


def indexed_chunks(path: pathlib.Path, topics):
    """A generator of {topic: ChunkMessages} per chunk, chunks in time order, for the wanted topics; or
    None when the file has no usable index or the chunks interleave in time on one of those topics
    (then a merge by time is needed: use rosbags' iteration). Each yielded chunk's memory is released
    with the next."""
    opened = _open_indexed(path, topics)
    return None if opened is None else _chunk_generator(*opened)


def _open_indexed(path: pathlib.Path, topics):
    """(open reader, the chunks holding wanted topics in time order, {channel id: topic}), or None (the
    reader closed) when the file has no usable index or its chunks interleave on a wanted topic."""
    reader = McapReader(path)
    try:
        reader.open()
    except ReaderError:
        return None
    try:
        wanted = {cid: channel.topic for cid, channel in reader.channels.items() if channel.topic in topics}
        chunks = sorted((c for c in (reader.chunks or []) if any(cid in wanted for cid in c.channel_count)),
                        key=lambda c: (c.message_start_time, c.chunk_start_offset))
        if not reader.chunks or reader.bio is None or not _in_order_per_channel(reader.bio, chunks, wanted):
            reader.close()
            return None
    except BaseException:
        reader.close()
        raise
    return reader, chunks, wanted


def _in_order_per_channel(stream, chunks, wanted) -> bool:
    """True when, channel by channel, every chunk's messages come after the previous chunk's (the
    message indexes are read once for their first and last log times, not kept)."""
    latest = {}
    for chunk in chunks:
        for cid in (c for c in chunk.message_index_offsets if c in wanted):
            entries = _message_entries(stream, chunk.message_index_offsets[cid])
            if entries is None:
                return False
            if entries.shape[0]:
                if entries[:, 0].min() < latest.get(cid, 0):
                    return False
                latest[cid] = int(entries[:, 0].max())
        if not chunk.message_index_offsets:
            return False
    return True


def _chunk_generator(reader, chunks, wanted):
    try:
        stream = reader.bio
        for chunk in chunks:
            records = np.frombuffer(_chunk_records(stream, chunk), dtype=np.uint8)
            found = {}
            for cid in (c for c in chunk.message_index_offsets if c in wanted):
                entries = _message_entries(stream, chunk.message_index_offsets[cid])
                if entries is None:
                    raise ReaderError("MCAP message index record is damaged")
                order = np.lexsort((entries[:, 1], entries[:, 0]))
                offsets = entries[order, 1].astype(np.int64)
                starts, stops = _payload_spans(records, offsets)
                found[wanted[cid]] = ChunkMessages(records, starts, stops, entries[order, 0].astype(np.int64))
            yield found
    finally:
        reader.close()
