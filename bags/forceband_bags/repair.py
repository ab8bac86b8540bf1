"""Recovery of bags whose writer never closed them (SIGKILL, power loss, full disk).

Such an MCAP file has every chunk the recorder flushed but no summary, footer or metadata.yaml; a sqlite3
bag has every committed transaction but no metadata.yaml. `salvage()` reads what is complete, in order,
and stops at the first truncated record; `repair()` writes a fresh, complete bag from it (rosbags Writer:
summary, metadata.yaml, the session metadata restored into custom_data) and keeps the damaged original
beside it as <bag>.damaged until the user deletes it.
"""
import dataclasses
import json
import pathlib
import shutil
import sqlite3
import struct

from mcap.exceptions import McapError
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.metadata import parse_qos
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from forceband_bags.session import CUSTOM_DATA_KEY, SESSION_TOPIC
from forceband_bags.typestore import STRING_TYPE, forceband_typestore

DAMAGED_SUFFIX = ".damaged"
MCAP_FOOTER_MAGIC = b"\x89MCAP0\r\n"


class BagRepairError(RuntimeError):
    """The bag cannot be read or rebuilt; the message says what is wrong."""


@dataclasses.dataclass
class SalvagedTopic:
    topic: str
    msgtype: str
    msgdef: str
    offered_qos_profiles: str = ""


@dataclasses.dataclass
class Salvage:
    """What survived: topics by id, and (topic id, log time ns, CDR bytes) in file order."""

    storage: str
    topics: dict
    messages: list
    stopped_early: str = ""

    def messages_on(self, topic: str):
        ids = {tid for tid, t in self.topics.items() if t.topic == topic}
        return [(stamp, data) for tid, stamp, data in self.messages if tid in ids]


def storage_files(bag_dir: pathlib.Path):
    """The storage files of a bag directory: *.mcap or *.db3."""
    return sorted(bag_dir.glob("*.mcap")) + sorted(bag_dir.glob("*.db3"))


def damage_reason(bag_dir) -> str:
    """Why this bag needs repair, or "" when it is complete (a file-compressed bag's *.mcap.zstd or
    *.db3.zstd files are whole: rosbag2 compresses a file once it is closed)."""
    bag_dir = pathlib.Path(bag_dir)
    files = storage_files(bag_dir)
    if not files and not list(bag_dir.glob("*.zstd")):
        return f"{bag_dir} holds no .mcap or .db3 file"
    if not (bag_dir / "metadata.yaml").is_file():
        return f"{bag_dir} has no metadata.yaml (the recorder did not close it)"
    for path in files:
        if path.suffix == ".mcap":
            with path.open("rb") as stream:
                stream.seek(0, 2)
                if stream.tell() < 45:
                    return f"{path.name} is truncated"
                stream.seek(-8, 2)
                if stream.read(8) != MCAP_FOOTER_MAGIC:
                    return f"{path.name} has no MCAP footer (the writer did not finish)"
    return ""


def _salvage_mcap(path: pathlib.Path, salvage: Salvage):
    schemas = {}
    with path.open("rb") as stream:
        try:
            for record in StreamReader(stream, record_size_limit=2**31).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    schema = schemas.get(record.schema_id)
                    if schema is None:
                        continue
                    salvage.topics[record.id] = SalvagedTopic(
                        record.topic, schema.name, schema.data.decode(),
                        record.metadata.get("offered_qos_profiles", ""))
                elif isinstance(record, Message) and record.channel_id in salvage.topics:
                    salvage.messages.append((record.channel_id, record.log_time, bytes(record.data)))
        except (McapError, EOFError, ValueError, IndexError, struct.error) as error:
            salvage.stopped_early = f"{path.name}: stopped at a truncated or damaged record ({error})"


def _salvage_sqlite(path: pathlib.Path, salvage: Salvage):
    try:
        connection = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
        try:
            definitions = {row[0]: row[1] for row in connection.execute(
                "SELECT topic_type, encoded_message_definition FROM message_definitions")}
            for topic_id, name, msgtype, qos in connection.execute(
                    "SELECT id, name, type, offered_qos_profiles FROM topics"):
                salvage.topics[topic_id] = SalvagedTopic(name, msgtype, definitions.get(msgtype, ""), qos)
            salvage.messages.extend(connection.execute(
                "SELECT topic_id, timestamp, data FROM messages ORDER BY id"))
        finally:
            connection.close()
    except sqlite3.DatabaseError as error:
        salvage.stopped_early = f"{path.name}: {error}"


def salvage(bag_dir) -> Salvage:
    """Everything complete in the bag's storage files, whether or not the writer closed them."""
    bag_dir = pathlib.Path(bag_dir)
    files = storage_files(bag_dir)
    if not files:
        raise BagRepairError(f"{bag_dir} holds no .mcap or .db3 file: is it a rosbag2 directory?")
    result = Salvage("mcap" if files[0].suffix == ".mcap" else "sqlite3", {}, [])
    for path in files:
        if path.stat().st_size == 0:
            result.stopped_early = f"{path.name} is empty"
            continue
        (_salvage_mcap if path.suffix == ".mcap" else _salvage_sqlite)(path, result)
    return result


def _definition(topic: SalvagedTopic):
    """(msgdef, rihs01) for the writer: our typestore when it knows the type, else the embedded text."""
    ours = forceband_typestore()
    if topic.msgtype in ours.types:
        return ours.generate_msgdef(topic.msgtype, ros_version=2)[0], ours.hash_rihs01(topic.msgtype)
    if not topic.msgdef:
        raise BagRepairError(f"topic {topic.topic}: type {topic.msgtype} has no embedded definition")
    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(topic.msgdef, topic.msgtype))
    return topic.msgdef, store.hash_rihs01(topic.msgtype)


def session_json(found: Salvage) -> str:
    """The last session description recorded on SESSION_TOPIC, or "" when there is none."""
    store = forceband_typestore()
    messages = found.messages_on(SESSION_TOPIC)
    return store.deserialize_cdr(messages[-1][1], STRING_TYPE).data if messages else ""


def write_salvage(found: Salvage, out_dir: pathlib.Path, storage: str) -> dict:
    """Writes a complete bag holding everything salvaged; returns per-topic counts."""
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    counts = {}
    with Writer(out_dir, version=9, storage_plugin=plugin) as writer:
        connections = {}
        for topic_id, topic in found.topics.items():
            msgdef, rihs01 = _definition(topic)
            qos = parse_qos(topic.offered_qos_profiles) if topic.offered_qos_profiles else []
            connections[topic_id] = writer.add_connection(topic.topic, topic.msgtype, msgdef=msgdef, rihs01=rihs01,
                                                          offered_qos_profiles=qos)
            counts[topic.topic] = 0
        for topic_id, stamp, data in found.messages:
            writer.write(connections[topic_id], stamp, data)
            counts[found.topics[topic_id].topic] += 1
        if text := session_json(found):
            writer.set_custom_data(CUSTOM_DATA_KEY, text)
        writer.set_custom_data("forceband.repair", json.dumps(
            {"stopped_early": found.stopped_early, "counts": counts}, sort_keys=True))
    return counts


def repair(bag_dir, keep_damaged: bool = True) -> dict:
    """Rebuilds an unclosed bag in place. Returns {"counts": {topic: n}, "stopped_early": str,
    "damaged_copy": path or ""}. A complete bag is left untouched (counts empty, reason "")."""
    bag_dir = pathlib.Path(bag_dir)
    if not bag_dir.is_dir():
        raise BagRepairError(f"{bag_dir} is not a directory: pass the rosbag2 directory (the one with the .mcap)")
    reason = damage_reason(bag_dir)
    if not reason:
        return {"counts": {}, "stopped_early": "", "damaged_copy": "", "reason": ""}
    found = salvage(bag_dir)
    if not found.topics:
        raise BagRepairError(f"nothing recoverable in {bag_dir}: {found.stopped_early or 'no topics were written'}")
    damaged = bag_dir.with_name(bag_dir.name + DAMAGED_SUFFIX)
    if damaged.exists():
        raise BagRepairError(f"{damaged} exists from an earlier repair: move or delete it first")
    bag_dir.rename(damaged)
    try:
        counts = write_salvage(found, bag_dir, found.storage)
    except BaseException:
        shutil.rmtree(bag_dir, ignore_errors=True)
        damaged.rename(bag_dir)
        raise
    if not keep_damaged:
        shutil.rmtree(damaged)
    return {"counts": counts, "stopped_early": found.stopped_early,
            "damaged_copy": str(damaged) if keep_damaged else "", "reason": reason}
