"""Fixtures for the driver tests: emulators on real ptys in a temporary folder, and the subject
samples they were built from (regenerated independently, to check what arrives)."""
import numpy as np
import pytest

from forceband_driver.emulators.factory import make_emulator, subject_stream
from forceband_driver.emulators.pty_device import Faults


@pytest.fixture
def emulate(tmp_path):
    """emulate(kind, **options) -> a started emulator whose link is tmp_path/kind; stopped at the end."""
    started = []

    def start(kind, link_name=None, faults=None, **options):
        emulator = make_emulator(kind, tmp_path / (link_name or kind), faults=faults or Faults(),
                                 record_times=True, **options)
        started.append(emulator.start())
        return emulator

    yield start
    for emulator in started:
        emulator.stop()


def _subject_rows(slots, user=0, seed=0, layout="anatomical"):
    slots = np.asarray(slots)
    signals = subject_stream(user, seed, layout).read(int(slots.max()) + 1)
    return signals, slots


@pytest.fixture
def subject_rows():
    """subject_rows(slots, user, seed, layout) -> (SessionSignals up to the last slot, slots): the
    subject samples an emulator streamed at those slots (slot n = stream sample n)."""
    return _subject_rows
