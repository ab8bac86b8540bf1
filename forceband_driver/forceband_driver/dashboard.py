"""The live terminal view of `forceband demo` (no ROS here: the demo feeds it messages' contents).

Per EMG channel the RMS over the last second with its mean removed (the raw stream carries a DC
electrode offset of millivolts that would otherwise hide the muscle activity; the driver itself
never filters), the IMU orientation as roll/pitch/yaw, the five fingertip forces, and for each
stream its measured rate, samples lost (from first_sample_index gaps) and connection state.
"""
import collections
import time

import numpy as np

from forceband_driver.imu.fusion import quaternion_to_euler_deg
from forceband_driver.schema import FINGERS

BAR_WIDTH = 24
FORCE_FULL_SCALE_N = 15.0
RMS_FULL_SCALE_UV = 100.0


class StreamCounter:
    """Rate over a sliding window and samples lost from index gaps."""

    def __init__(self, window_s: float = 2.0):
        self._events = collections.deque()
        self._window_s = window_s
        self.next_index = None
        self.lost = 0
        self.total = 0

    def add(self, first_index: int, count: int, now: float):
        if self.next_index is not None and first_index > self.next_index:
            self.lost += first_index - self.next_index
        self.next_index = first_index + count
        self.total += count
        self._events.append((now, count))
        while self._events and now - self._events[0][0] > self._window_s:
            self._events.popleft()

    def rate(self, now: float) -> float:
        while self._events and now - self._events[0][0] > self._window_s:
            self._events.popleft()
        return sum(count for _, count in self._events) / self._window_s


class Dashboard:
    def __init__(self, emg_window_samples: int = 250):
        self.emg = StreamCounter()
        self.imu = StreamCounter()
        self.force = StreamCounter()
        self.channel_names = ()
        self._emg_window = collections.deque(maxlen=emg_window_samples)
        self.orientation_wxyz = np.array([1.0, 0.0, 0.0, 0.0])
        self.forces_n = np.zeros(len(FINGERS))
        self.states = {}

    def add_emg(self, first_index, channel_names, data: np.ndarray, now=None):
        now = time.monotonic() if now is None else now
        self.channel_names = tuple(channel_names)
        self.emg.add(first_index, len(data), now)
        self._emg_window.extend(data)

    def add_imu(self, index, orientation_wxyz, now=None):
        self.imu.add(index, 1, time.monotonic() if now is None else now)
        self.orientation_wxyz = np.asarray(orientation_wxyz, dtype=np.float64)

    def add_force(self, first_index, forces: np.ndarray, now=None):
        self.force.add(first_index, len(forces), time.monotonic() if now is None else now)
        self.forces_n = forces[-1]

    def set_state(self, stream: str, state: str):
        self.states[stream] = state

    def emg_rms(self) -> np.ndarray:
        if not self._emg_window:
            return np.zeros(len(self.channel_names))
        window = np.asarray(self._emg_window, dtype=np.float64)
        return np.sqrt(np.mean((window - window.mean(axis=0)) ** 2, axis=0))

    def render(self, elapsed_s: float, duration_s: float) -> str:
        now = time.monotonic()
        lines = [f"ForceBand live  {elapsed_s:5.1f} / {duration_s:.0f} s   (Ctrl-C stops)", ""]
        for label, counter, key in (("EMG  ", self.emg, "cyton"), ("IMU  ", self.imu, "imu"),
                                    ("force", self.force, "fsr")):
            lines.append(f"{label} {counter.rate(now):6.1f} Hz  {counter.total:7d} samples  "
                         f"{counter.lost:5d} lost  [{self.states.get(key, 'waiting')}]")
        lines += ["", "EMG RMS (uV, 1 s, mean removed)"]
        for name, rms in zip(self.channel_names, self.emg_rms()):
            lines.append(f"  {name:>5} {rms:7.1f} {bar(rms / RMS_FULL_SCALE_UV)}")
        roll, pitch, yaw = quaternion_to_euler_deg(self.orientation_wxyz)
        lines += ["", f"IMU orientation  roll {roll:+7.1f}  pitch {pitch:+7.1f}  yaw {yaw:+7.1f} deg",
                  "", "Fingertip force (N)"]
        for finger, force in zip(FINGERS, self.forces_n):
            lines.append(f"  {finger:>6} {force:6.2f} {bar(force / FORCE_FULL_SCALE_N)}")
        return "\n".join(lines)

    def summary_line(self, elapsed_s: float) -> str:
        now = time.monotonic()
        roll, pitch, yaw = quaternion_to_euler_deg(self.orientation_wxyz)
        rms = " ".join(f"{value:.0f}" for value in self.emg_rms())
        forces = " ".join(f"{value:.1f}" for value in self.forces_n)
        return (f"t={elapsed_s:5.1f}s emg {self.emg.rate(now):.0f}Hz lost {self.emg.lost} | imu "
                f"{self.imu.rate(now):.0f}Hz lost {self.imu.lost} | force {self.force.rate(now):.0f}Hz lost "
                f"{self.force.lost} | rms uV [{rms}] | rpy [{roll:+.0f} {pitch:+.0f} {yaw:+.0f}] | N [{forces}]")


def bar(fraction: float) -> str:
    filled = int(round(min(max(fraction, 0.0), 1.0) * BAR_WIDTH))
    return "#" * filled + "." * (BAR_WIDTH - filled)
