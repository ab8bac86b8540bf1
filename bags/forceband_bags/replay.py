"""The ROS-free core of replay: a bag's messages, in log-time order, handed to a publish function at
their original relative timing (scaled by `rate`), optionally looping. The node shell supplies rclpy
publishers; tests and tools may supply any callable."""
import pathlib
import threading
import time

from rosbags.rosbag2 import Reader
from rosbags.rosbag2.errors import ReaderError

from forceband_bags.repair import damage_reason


class ReplayError(RuntimeError):
    """The bag cannot be replayed as asked; the message says why."""


class BagPlayback:
    def __init__(self, bag_dir, rate: float = 1.0, topics=(), loop: bool = False):
        self.path = pathlib.Path(bag_dir)
        if not rate > 0:
            raise ReplayError(f"rate must be > 0 (1.0 = real time), got {rate}")
        if not self.path.is_dir():
            raise ReplayError(f"{self.path} is not a rosbag2 directory")
        reason = damage_reason(self.path)
        if reason:
            raise ReplayError(f"{reason}: run `forceband bag repair {self.path}` first")
        self.rate, self.loop = float(rate), bool(loop)
        try:
            with Reader(self.path) as reader:
                available = {c.topic: c.msgtype for c in reader.connections}
        except (ReaderError, OSError) as error:
            raise ReplayError(f"cannot read {self.path}: {error}") from error
        missing = sorted(set(topics) - set(available))
        if missing:
            raise ReplayError(f"topics {missing} are not in the bag; it has {sorted(available)}")
        self.topics = {t: available[t] for t in (topics or available)}

    def messages(self):
        """(topic, log time ns, CDR bytes) in time order, streamed from disk."""
        with Reader(self.path) as reader:
            connections = [c for c in reader.connections if c.topic in self.topics]
            for connection, stamp, data in reader.messages(connections=connections):
                yield connection.topic, stamp, bytes(data)

    def play(self, publish, stop: threading.Event | None = None, clock=time.monotonic) -> int:
        """Calls publish(topic, data) for every message at its scaled relative time; returns how many.
        Stops early when `stop` is set."""
        stop = stop or threading.Event()
        published = 0
        while not stop.is_set():
            wall_start, bag_start = clock(), None
            for topic, stamp, data in self.messages():
                if bag_start is None:
                    bag_start = stamp
                delay = wall_start + (stamp - bag_start) / 1e9 / self.rate - clock()
                if delay > 0 and stop.wait(delay):
                    return published
                publish(topic, data)
                published += 1
            if not self.loop:
                break
        return published
