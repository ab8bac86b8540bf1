"""One more channel for a finished, indexed MCAP file, without rewriting what is there.

Everything of the original up to its DataEnd record (header, schemas, channels, chunks, message
indexes, metadata, attachments) stays byte for byte; the new messages go into chunks of their own
after it, followed by a new DataEnd, a summary (the original's schemas, channels, statistics and
indexes plus the new ones) and footer. Readers that go by the chunk index (rosbags, the mcap
library; checked in the tests) merge the new chunks in by log time, so the file still iterates in
time order. Schema, channel, chunk, index, summary and footer records are the mcap library's record
types; the new Message records, all of one length, are laid out with numpy in the layout
mcap_index reads back. Nothing of the original is re-encoded.

Use: `MessageAppender(source, tail_path, ...)` checks the source and finds where its data section
ends; `add_messages()` writes chunks to `tail_path` as they fill, so memory stays bounded; copy the
source to the target (any way, e.g. in a background thread); `finish(target, metadata)` cuts the copy
at the original DataEnd and appends the tail, any replacement Metadata records (rosbag2 keeps a copy of
the bag's metadata.yaml in one named "rosbag2"; the summary then indexes the new record, the old one
stays in the data section unindexed), summary and footer.
"""
import io
import os
import pathlib
import shutil
import zlib

import numpy as np
from mcap.data_stream import RecordBuilder
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import FOOTER_SIZE, make_reader
from mcap.records import (Channel, Chunk, ChunkIndex, DataEnd, Footer, MessageIndex, Metadata, MetadataIndex,
                          Schema, Statistics, SummaryOffset)
from mcap.stream_reader import MAGIC_SIZE, StreamReader
from mcap.writer import MCAP0_MAGIC

from forceband_bags.mcap_index import MESSAGE_RECORD_HEADER

DATA_END_SIZE = 1 + 8 + 4
"""opcode, record length, data section CRC."""
CHUNK_BYTES = 1 << 20


class AppendError(ValueError):
    """The source is not a finished, indexed MCAP file this module can extend (use a rosbags Writer)."""


def data_end_offset(stream) -> int:
    """Where the original DataEnd record starts (everything before it is kept as it is)."""
    stream.seek(-(FOOTER_SIZE + MAGIC_SIZE), io.SEEK_END)
    footer = next(StreamReader(stream, skip_magic=True).records)
    if not isinstance(footer, Footer) or footer.summary_start == 0:
        raise AppendError("the MCAP file has no summary section")
    stream.seek(footer.summary_start - DATA_END_SIZE)
    data_end = next(StreamReader(stream, skip_magic=True).records)
    if not isinstance(data_end, DataEnd):
        raise AppendError("the MCAP summary does not follow a DataEnd record")
    return footer.summary_start - DATA_END_SIZE


class MessageAppender:
    """Messages on one new channel (schema + channel given), appended to a copy of `source`."""

    def __init__(self, source: pathlib.Path, tail_path: pathlib.Path, topic: str, schema_name: str,
                 schema_encoding: str, schema_data: bytes, message_encoding: str, channel_metadata: dict):
        try:
            with source.open("rb") as stream:
                self.summary = make_reader(stream).get_summary()
                self.data_end = data_end_offset(stream)
        except (McapError, StopIteration, OSError, ValueError) as error:
            raise AppendError(f"{source.name} cannot be extended in place: {error}") from error
        if self.summary is None or self.summary.statistics is None or not self.summary.chunk_indexes:
            raise AppendError(f"{source.name} has no statistics or chunk index")
        self.schema = Schema(id=max(self.summary.schemas, default=0) + 1, name=schema_name,
                             encoding=schema_encoding, data=schema_data)
        self.channel = Channel(id=max(self.summary.channels, default=0) + 1, topic=topic,
                               message_encoding=message_encoding, schema_id=self.schema.id,
                               metadata=channel_metadata)
        self.count, self.start, self.end = 0, None, None
        self._tail = tail_path.open("xb")
        self._chunk_indexes, self._metadata_indexes = [], []
        head = RecordBuilder()
        self.schema.write(head)
        self.channel.write(head)
        self._tail.write(head.end())
        self._reset_chunk()

    def _reset_chunk(self):
        self._records = RecordBuilder()
        self._index = []
        self._chunk_start, self._chunk_end = None, None

    def add_messages(self, log_times: np.ndarray, payloads: np.ndarray):
        """Messages of one length: log times (n,) and payloads as the rows of an (n, size) uint8 table.
        Their Message records (opcode, length, channel, sequence 0, log time, publish time = log time,
        payload) are laid out with numpy, a chunk of about CHUNK_BYTES at a time."""
        log_times = np.asarray(log_times, dtype=np.int64)
        payloads = np.asarray(payloads, dtype=np.uint8)
        row = MESSAGE_RECORD_HEADER + payloads.shape[1]
        records = np.zeros((log_times.size, row), np.uint8)
        records[:, 0] = Opcode.MESSAGE
        records[:, 1:9] = np.frombuffer(np.uint64(row - 9).astype("<u8").tobytes(), np.uint8)
        records[:, 9:11] = np.frombuffer(np.uint16(self.channel.id).astype("<u2").tobytes(), np.uint8)
        records[:, 15:23] = log_times.astype("<u8").view(np.uint8).reshape(-1, 8)
        records[:, 23:31] = records[:, 15:23]
        records[:, MESSAGE_RECORD_HEADER:] = payloads
        done = 0
        while done < log_times.size:
            take = max(1, min(log_times.size - done, (CHUNK_BYTES - self._records.count) // row))
            part = slice(done, done + take)
            offsets = self._records.count + np.arange(take, dtype=np.int64) * row
            self._index += zip(log_times[part].tolist(), offsets.tolist())
            self._records.write(records[part].tobytes())
            first, last = int(log_times[part].min()), int(log_times[part].max())
            self._chunk_start = first if self._chunk_start is None else min(self._chunk_start, first)
            self._chunk_end = last if self._chunk_end is None else max(self._chunk_end, last)
            self.count += take
            done += take
            if self._records.count >= CHUNK_BYTES:
                self.flush()

    def flush(self):
        """Write out the chunk being filled (count, start and end then cover every message added)."""
        if not self._index:
            return
        data = self._records.end()
        chunk = Chunk(compression="", data=data, message_start_time=self._chunk_start,
                      message_end_time=self._chunk_end, uncompressed_crc=zlib.crc32(data),
                      uncompressed_size=len(data))
        out = RecordBuilder()
        chunk.write(out)
        chunk_length = out.count
        MessageIndex(channel_id=self.channel.id, records=self._index).write(out)
        index_length = out.count - chunk_length
        chunk_start = self.data_end + self._tail.tell()
        self._tail.write(out.end())
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=self._chunk_start, message_end_time=self._chunk_end, chunk_start_offset=chunk_start,
            chunk_length=chunk_length, message_index_offsets={self.channel.id: chunk_start + chunk_length},
            message_index_length=index_length, compression="", compressed_size=len(data),
            uncompressed_size=len(data)))
        self.start = self._chunk_start if self.start is None else min(self.start, self._chunk_start)
        self.end = self._chunk_end if self.end is None else max(self.end, self._chunk_end)
        self._reset_chunk()

    def close(self):
        """Stop without finishing (after a failure); the tail file is left to the caller to delete."""
        self._tail.close()

    def finish(self, target: pathlib.Path, metadata: dict = None):
        """`target` holds a byte copy of the source: cut it at the DataEnd, append the new chunks, the
        Metadata records given ({name: {key: value}}, each replacing the original's of that name in the
        index), DataEnd, summary and footer."""
        self.flush()
        for name, values in (metadata or {}).items():
            records = RecordBuilder()
            Metadata(name=name, metadata=values).write(records)
            data = records.end()
            self._metadata_indexes.append(MetadataIndex(offset=self.data_end + self._tail.tell(), length=len(data),
                                                        name=name))
            self._tail.write(data)
        self._tail.close()
        with target.open("r+b") as out, pathlib.Path(self._tail.name).open("rb") as tail:
            out.truncate(self.data_end)
            out.seek(self.data_end)
            shutil.copyfileobj(tail, out, 1 << 22)
            records = RecordBuilder()
            DataEnd(data_section_crc=0).write(records)
            out.write(records.end())
            out.write(self._summary(out.tell()))
        os.unlink(self._tail.name)

    def _summary(self, summary_start: int) -> bytes:
        original = self.summary
        stats = original.statistics
        replaced = {m.name for m in self._metadata_indexes}
        counts = dict(stats.channel_message_counts)
        counts[self.channel.id] = self.count
        starts = [t for t in (stats.message_start_time if stats.message_count else None, self.start) if t is not None]
        ends = [t for t in (stats.message_end_time if stats.message_count else None, self.end) if t is not None]
        statistics = Statistics(
            attachment_count=stats.attachment_count, channel_count=stats.channel_count + 1,
            channel_message_counts=counts, chunk_count=stats.chunk_count + len(self._chunk_indexes),
            message_count=stats.message_count + self.count, message_start_time=min(starts, default=0),
            message_end_time=max(ends, default=0), metadata_count=stats.metadata_count + len(self._metadata_indexes),
            schema_count=stats.schema_count + 1)
        groups = [(Opcode.SCHEMA, [*original.schemas.values(), self.schema]),
                  (Opcode.CHANNEL, [*original.channels.values(), self.channel]),
                  (Opcode.STATISTICS, [statistics]),
                  (Opcode.CHUNK_INDEX, [*original.chunk_indexes, *self._chunk_indexes]),
                  (Opcode.ATTACHMENT_INDEX, list(original.attachment_indexes)),
                  (Opcode.METADATA_INDEX, [*(m for m in original.metadata_indexes if m.name not in replaced),
                                           *self._metadata_indexes])]
        builder = RecordBuilder()
        offsets = []
        for opcode, group in groups:
            if not group:
                continue
            begin = builder.count
            for record in group:
                record.write(builder)
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + begin,
                                         group_length=builder.count - begin))
        summary_offset_start = summary_start + builder.count
        for offset in offsets:
            offset.write(builder)
        summary = builder.end()
        crc = zlib.crc32(summary)
        footer_head = RecordBuilder()
        Footer(summary_start=summary_start, summary_offset_start=summary_offset_start, summary_crc=0).write(footer_head)
        crc = zlib.crc32(footer_head.end()[:-4], crc)
        footer = RecordBuilder()
        Footer(summary_start=summary_start, summary_offset_start=summary_offset_start, summary_crc=crc).write(footer)
        return summary + footer.end() + MCAP0_MAGIC
