"""ROS shell of the recorder: subscribes (raw CDR, STREAM_QOS) and hands every message to BagRecorder.

Topics: the four session streams (STREAM_TOPIC_TYPES) subscribed at start, plus `extra_topics` whose
types are looked up in the graph until they appear. Ctrl-C / SIGTERM close the bag completely; the
per-topic counts and first_sample_index gaps go to the log and to /diagnostics.
"""
import pathlib

from rclpy.node import Node

from forceband_bags.recorder import STORAGES, STREAM_TOPIC_TYPES, BagRecorder, RecorderError, default_bag_name
from forceband_bags.ros_types import message_class
from forceband_bags.session import SessionMetadata, SessionMetadataError
from forceband_driver.ros_common import (STREAM_QOS, DiagnosticsPublisher, ParameterError, ParameterSpec,
                                         declare_parameters, non_empty, non_negative, positive, run_node)

NODE_NAME = "recorder"
SESSION_PARAMETERS = ("user_id", "electrode_layout", "session_kind", "action", "gesture", "object_name",
                      "object_weight_kg", "notes")


class RecorderNode(Node):
    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        defaults = SessionMetadata()
        value = declare_parameters(self, (
            ParameterSpec("output_dir", "forceband_bags", "directory that receives the bag", non_empty,
                          "output_dir must name a directory, e.g. output_dir:=forceband_bags"),
            ParameterSpec("bag_name", "", "bag directory name; empty: <user>_<kind>_<UTC time>"),
            ParameterSpec("storage", "mcap", "mcap (default) or sqlite3", lambda v: v in STORAGES,
                          f"storage must be one of {', '.join(STORAGES)}"),
            ParameterSpec("topics", list(STREAM_TOPIC_TYPES), "session streams to record",
                          lambda v: set(v) <= set(STREAM_TOPIC_TYPES),
                          f"topics must be among {', '.join(STREAM_TOPIC_TYPES)}; list other topics in extra_topics"),
            ParameterSpec("extra_topics", [""], "more topics, any type found in the graph"),
            ParameterSpec("flush_period_s", 1.0, "longest data loss on SIGKILL / power loss", positive,
                          "flush_period_s must be > 0 s"),
            ParameterSpec("fsync", False, "also force every flush to the disk"),
            ParameterSpec("report_period_s", 2.0, "period of /diagnostics reports", positive,
                          "report_period_s must be > 0 s"),
            ParameterSpec("duration_s", 0.0, "stop after this long; 0 records until Ctrl-C", non_negative,
                          "duration_s must be >= 0 (0: until Ctrl-C)"),
        ) + tuple(ParameterSpec(name, getattr(defaults, name), f"session metadata: {name}")
                  for name in SESSION_PARAMETERS))
        try:
            self.session = SessionMetadata.from_mapping({name: value[name] for name in SESSION_PARAMETERS})
        except SessionMetadataError as error:
            raise ParameterError(f"session metadata parameters: {error}") from error
        path = pathlib.Path(value["output_dir"]).expanduser() / (value["bag_name"] or default_bag_name(self.session))
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as error:
            raise RecorderError(f"cannot create the output directory {path.parent}: {error.strerror}") from error
        self.recorder = BagRecorder(path, self.session, storage=value["storage"],
                                    flush_period_s=value["flush_period_s"], fsync=value["fsync"])
        self.recorder.open(self.get_clock().now().nanoseconds)
        self.failure = ""
        self._diagnostics = DiagnosticsPublisher(self, hardware_id=str(path))
        self._subscriptions_by_topic = {}
        for topic in value["topics"]:
            self._subscribe(topic, STREAM_TOPIC_TYPES[topic])
        self._pending_topics = [t for t in value["extra_topics"] if t and t not in self._subscriptions_by_topic]
        if self._pending_topics:
            self.create_timer(0.2, self._discover_topics)
        self.create_timer(value["report_period_s"], self._report)
        if value["duration_s"] > 0:
            self.create_timer(value["duration_s"], self._stop)
        self.get_logger().info(f"recording {', '.join(self._subscriptions_by_topic)} to {path}")

    def _subscribe(self, topic: str, msgtype: str):
        self.recorder.add_topic(topic, msgtype)
        self._subscriptions_by_topic[topic] = self.create_subscription(
            message_class(msgtype), topic, lambda data, t=topic: self._on_message(t, data), STREAM_QOS, raw=True)

    def _discover_topics(self):
        graph = dict(self.get_topic_names_and_types())
        for topic in list(self._pending_topics):
            if topic in graph:
                try:
                    self._subscribe(topic, graph[topic][0])
                except (LookupError, RecorderError) as error:
                    self.get_logger().error(f"cannot record {topic}: {error}")
                self._pending_topics.remove(topic)

    def _on_message(self, topic: str, data: bytes):
        if self.failure or not self.recorder.is_open:
            return
        try:
            gap = self.recorder.write(topic, self.get_clock().now().nanoseconds, data)
        except RecorderError as error:
            if not self.recorder.is_open:
                return                      # a message that raced stop_recording(): nothing to record
            self.failure = str(error)
            self.get_logger().fatal(self.failure)
            self._report()
            self.context.try_shutdown()     # a recorder that cannot write must not look like it records
            return
        if gap is not None:
            self.get_logger().warn(f"{topic}: first_sample_index jumped from {gap.expected} to {gap.received} "
                                   f"({gap.missing:+d} samples)")

    def _report(self):
        statuses = []
        for topic, stats in self.recorder.report().items():
            missing = sum(g["received"] - g["expected"] for g in stats["gaps"])
            level = "error" if self.failure else ("warn" if stats["gaps"] else "ok")
            message = self.failure or f"{stats['count']} messages, {len(stats['gaps'])} gaps ({missing} samples)"
            statuses.append((topic, level, message, {"count": stats["count"], "samples": stats["samples"],
                                                    "gaps": len(stats["gaps"]), "missing_samples": missing}))
        self._diagnostics.publish(statuses)

    def _stop(self):
        self.get_logger().info("duration reached, stopping")
        self.context.try_shutdown()

    def stop_recording(self) -> dict:
        """Unsubscribes and closes the bag (idempotent); returns the per-topic report."""
        for subscription in self._subscriptions_by_topic.values():
            self.destroy_subscription(subscription)
        self._subscriptions_by_topic.clear()
        self._pending_topics.clear()
        if self.recorder.is_open:
            try:
                report = self.recorder.close()
                summary = ", ".join(f"{t}: {s['count']} msgs, {len(s['gaps'])} gaps" for t, s in report.items())
                self.get_logger().info(f"closed {self.recorder.path}: {summary}")
            except RecorderError as error:
                self.get_logger().fatal(str(error))
        return self.recorder.report()

    def destroy_node(self):
        """Closes the bag first, so Ctrl-C / SIGTERM / duration_s always leave a complete recording."""
        self.stop_recording()
        super().destroy_node()


def main(args=None) -> int:
    created = []

    def make_node():
        created.append(RecorderNode())
        return created[-1]
    code = run_node(make_node, "forceband_bags", NODE_NAME, args, user_errors=(RecorderError,))
    return 1 if created and created[0].failure else code
