"""Coloured noise that continues seamlessly across calls (filter state is carried between blocks)."""
import numpy as np
from scipy import signal

from forceband_driver.schema import SAMPLE_RATE_HZ


class FilteredNoise:
    """Unit-RMS Gaussian noise shaped by a Butterworth filter, drawn block by block from one Generator.

    Drawing n1 then n2 samples gives exactly the samples of drawing n1 + n2 at once."""

    def __init__(self, rng, channels, band_hz, order=4):
        btype = "bandpass" if np.ndim(band_hz) else "lowpass"
        self.sos = signal.butter(order, band_hz, btype, fs=SAMPLE_RATE_HZ, output="sos")
        _, response = signal.sosfreqz(self.sos, worN=4096)
        self.scale = 1.0 / np.sqrt(np.mean(np.abs(response) ** 2))
        self.rng = rng
        self.channels = channels
        self.state = np.zeros((self.sos.shape[0], 2, channels))
        self._warm_up()

    def _warm_up(self):
        """Runs the filter for a while so the first samples are already stationary."""
        self.draw(int(5 * SAMPLE_RATE_HZ))

    def draw(self, n):
        white = self.rng.standard_normal((n, self.channels))
        shaped, self.state = signal.sosfilt(self.sos, white, axis=0, zi=self.state)
        return shaped * self.scale


class StatefulFilter:
    """A Butterworth filter applied block by block to a multichannel signal, state carried."""

    def __init__(self, channels, band_hz, order=2, btype="lowpass"):
        self.sos = signal.butter(order, band_hz, btype, fs=SAMPLE_RATE_HZ, output="sos")
        self.state = np.zeros((self.sos.shape[0], 2, channels))

    def __call__(self, x):
        y, self.state = signal.sosfilt(self.sos, x, axis=0, zi=self.state)
        return y
