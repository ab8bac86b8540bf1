"""What every emulated serial device shares: a pty with a stable symlink, real-time sample
pacing, fault injection (garbage, dropped packets, unplug) and a command channel.

The emulator keeps the pty slave open itself, in raw mode, so a client that opens and closes the
port never hangs it up, exactly like a USB-serial adapter that stays plugged in. Unplugging closes
both ends and removes the symlink; replugging makes a fresh pty behind the same link path, with
the device back in its power-on state (idle, counter restarting).
"""
import dataclasses
import os
import pathlib
import select
import threading
import time
import tty

import numpy as np

from forceband_driver.clock import NS_PER_S


@dataclasses.dataclass
class Faults:
    garbage_rate: float = 0.0     # probability per packet of random bytes or a truncated packet
    drop_rate: float = 0.0        # probability per packet of not sending it (the counter advances)
    unplug_after_s: float = 0.0   # > 0: unplug this long after the emulator starts ...
    unplug_for_s: float = 0.0     # ... and replug after this long

    def validate(self):
        for name in ("garbage_rate", "drop_rate"):
            if not 0.0 <= getattr(self, name) < 1.0:
                raise ValueError(f"{name} must be in [0, 1), got {getattr(self, name)}")
        if self.unplug_after_s < 0 or self.unplug_for_s < 0:
            raise ValueError("unplug times must be >= 0")


class PtyLink:
    """A pty whose slave is reachable at `path` (a symlink) while plugged in."""

    def __init__(self, path):
        self.path = pathlib.Path(path)
        self.master = None
        self._slave = None

    def plug(self):
        if self.path.is_symlink() or self.path.exists():
            if not self.path.is_symlink():
                raise FileExistsError(f"{self.path} exists and is not a symlink; choose another --link")
            self.path.unlink()
        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        self.master, self._slave = master, slave
        self.path.parent.mkdir(parents=True, exist_ok=True)
        os.symlink(os.ttyname(slave), self.path)

    def unplug(self):
        if self.path.is_symlink():
            self.path.unlink()
        for fd in (self.master, self._slave):
            if fd is not None:
                os.close(fd)
        self.master = self._slave = None

    @property
    def plugged(self) -> bool:
        return self.master is not None

    def write(self, data: bytes) -> int:
        """Non-blocking: bytes nobody reads are dropped once the pty buffer is full, as a USB
        adapter drops them when no host reads."""
        try:
            return os.write(self.master, data)
        except BlockingIOError:
            return 0

    def read(self) -> bytes:
        try:
            return os.read(self.master, 4096)
        except (BlockingIOError, OSError):
            return b""


class PacedDevice:
    """Runs a device in a thread: one sample slot every 1/sample_rate s on the host clock,
    starting at `epoch_ns` (share it between emulators so their subject samples coincide).

    Subclasses implement `handle_command(data)` and `packet(signals, k)` and set
    `self.streaming`; `source.read(n)` yields the subject samples (SessionSignals)."""

    read_ahead = 25     # subject samples generated at once (0.1 s), to keep the pacing loop light

    def __init__(self, link_path, source, sample_rate: float, faults: Faults = None, seed: int = 0,
                 epoch_ns: int = None, record_times: bool = False, name: str = "device"):
        self.link = PtyLink(link_path)
        self.source = source
        self.sample_rate = float(sample_rate)
        self.faults = faults or Faults()
        self.faults.validate()
        self.rng = np.random.default_rng(seed + 7919)
        self.epoch_ns = epoch_ns
        self.name = name
        self.streaming = False
        self.sent_samples = 0              # samples put on the wire while streaming
        self.dropped_samples = 0           # samples deliberately not sent (drop_rate or unplugged)
        self.unplugs = 0
        self.record_times = record_times
        self.sent_slots = []               # per sent sample: its slot number since the epoch
        self.scheduled_ns = []             # per sent sample: its slot time on the host clock
        self.written_ns = []               # per sent sample: when its last byte was written
        self._buffer = None
        self._buffer_pos = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"emulate-{name}", daemon=True)

    def start(self):
        self.link.plug()
        self._thread.start()
        return self

    def stop(self):
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(5.0)
        if self.link.plugged:
            self.link.unplug()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    def reply(self, data: bytes):
        self.link.write(data)

    def handle_command(self, data: bytes):
        raise NotImplementedError

    def packet(self, signals, k: int) -> bytes:
        """Bytes for the next streamed sample: row k of the SessionSignals `signals`."""
        raise NotImplementedError

    def power_on(self):
        """State after (re)plugging: idle."""
        self.streaming = False

    def _next_sample(self) -> int:
        """Row of self._buffer holding the subject sample of the next slot."""
        if self._buffer is None or self._buffer_pos >= len(self._buffer.emg_uv):
            self._buffer = self.source.read(self.read_ahead)
            self._buffer_pos = 0
        self._buffer_pos += 1
        return self._buffer_pos - 1

    def _run(self):
        period_ns = NS_PER_S / self.sample_rate
        start_ns = time.time_ns()
        epoch_ns = self.epoch_ns = self.epoch_ns if self.epoch_ns is not None else start_ns
        slot = max(0, int((start_ns - epoch_ns) // period_ns))
        for _ in range(slot):                          # catch up with a shared epoch
            self._next_sample()
        unplug_at = start_ns + self.faults.unplug_after_s * NS_PER_S if self.faults.unplug_after_s > 0 else None
        replug_at = None
        while not self._stop.is_set():
            now = time.time_ns()
            if unplug_at is not None and now >= unplug_at:
                self.link.unplug()
                self.unplugs += 1
                unplug_at, replug_at = None, now + self.faults.unplug_for_s * NS_PER_S
            if replug_at is not None and now >= replug_at:
                self.link.plug()
                self.power_on()
                replug_at = None
            out = bytearray()
            slots_sent = []
            while epoch_ns + slot * period_ns <= now:
                k = self._next_sample()
                if self.link.plugged and self.streaming:
                    out += self._with_faults(self.packet(self._buffer, k), slots_sent, slot)
                elif self.streaming or replug_at is not None:
                    self.dropped_samples += 1
                slot += 1
            if out and self.link.plugged:
                if self.record_times:   # before the write: a reader may decode these samples at once
                    self.sent_slots.extend(slots_sent)
                    self.scheduled_ns.extend(int(epoch_ns + n * period_ns) for n in slots_sent)
                self.link.write(bytes(out))
                if self.record_times:
                    self.written_ns.extend([time.time_ns()] * len(slots_sent))
            if not self.link.plugged:
                self._stop.wait(0.01)
                continue
            wait_s = max(0.0, (epoch_ns + slot * period_ns - time.time_ns()) / NS_PER_S)
            readable, _, _ = select.select([self.link.master], [], [], wait_s)
            if readable:
                data = self.link.read()
                if data:
                    self.handle_command(data)

    def _with_faults(self, packet: bytes, slots_sent, slot: int) -> bytes:
        if self.faults.drop_rate and self.rng.random() < self.faults.drop_rate:
            self.dropped_samples += 1
            return b""
        self.sent_samples += 1
        slots_sent.append(slot)
        if self.faults.garbage_rate and self.rng.random() < self.faults.garbage_rate:
            if self.rng.random() < 0.5:
                return self.rng.integers(0, 256, int(self.rng.integers(1, 40)), dtype=np.uint8).tobytes() + packet
            self.sent_samples -= 1               # a truncated packet is a lost sample
            slots_sent.pop()
            return packet[:int(self.rng.integers(1, len(packet)))]
        return packet
