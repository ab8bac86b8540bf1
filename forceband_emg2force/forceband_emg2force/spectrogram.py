"""The STFT front end of the spectrogram branch: S = STFT(X) in R^{(C+D) x F x T'} (paper section 3).

Computed inside the model with torch.stft, so training, live inference and labeling share it exactly.
A log-magnitude keeps the dynamic range of muscle activity (whose median frequency shifts with
activation) in a range a small image encoder can use.
"""
from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class SpectrogramConfig:
    n_fft: int = 64
    """64 samples = 256 ms at 250 Hz: F = 33 bins of 3.9 Hz, enough to see the EMG spectrum move."""
    hop: int = 32
    """128 ms between frames (half-overlapping): T' = N / 32 + 1 = 40 frames for a 5-s window."""

    def __post_init__(self):
        if self.n_fft < 8 or not 0 < self.hop <= self.n_fft:
            raise ValueError(f"spectrogram n_fft={self.n_fft} must be >= 8 and hop={self.hop} in (0, n_fft]")

    @property
    def num_bins(self) -> int:
        return self.n_fft // 2 + 1

    def num_frames(self, num_samples: int) -> int:
        return num_samples // self.hop + 1


def log_spectrogram(x: torch.Tensor, config: SpectrogramConfig) -> torch.Tensor:
    """(B, K, N) time series -> (B, K, F, T') log(1 + |STFT|), Hann window, centred frames."""
    batch, channels, samples = x.shape
    window = torch.hann_window(config.n_fft, device=x.device, dtype=x.dtype)
    spectrum = torch.stft(x.reshape(batch * channels, samples), n_fft=config.n_fft, hop_length=config.hop,
                          window=window, center=True, pad_mode="reflect", return_complex=True)
    magnitude = torch.log1p(spectrum.abs())
    return magnitude.reshape(batch, channels, magnitude.shape[-2], magnitude.shape[-1])
