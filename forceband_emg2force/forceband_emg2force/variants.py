"""The rows of `forceband ablate`, without heavy imports so the CLI can offer them as choices."""
from dataclasses import dataclass

CHANNEL_SUBSETS = {
    4: ("EPB", "ED", "FDP", "FDS"),
    2: ("ED", "FDS"),
    1: ("ED",),
}
"""Masks of the anatomical layout after the paper's baselines (section 5.1): a single dorsal channel
(extensor digitorum), two channels over opposing extensor and flexor regions, and four channels spread
around the forearm (the sites nearest the dorsal, radial, volar and ulnar quarters: ED 0, EPB 60, FDS 185
and FDP 215 degrees in forceband_driver.subject.constants.MUSCLE_ANGLE_DEG)."""


@dataclass
class Variant:
    key: str
    name: str
    layout: str
    kind: str = "emg2force"
    overrides: dict = None


def variants():
    return [
        Variant("full", "full (8 ch anatomical)", "anatomical"),
        Variant("no-imu", "no IMU", "anatomical", overrides={"use_imu": False}),
        Variant("no-spectrogram", "no spectrogram", "anatomical", overrides={"use_spectrogram": False}),
        *(Variant(f"{n}ch", f"{n} ch (mask)", "anatomical", overrides={"active_channels": list(CHANNEL_SUBSETS[n])})
          for n in (4, 2, 1)),
        Variant("even", "8 ch even", "even"),
        Variant("ridge", "classical RMS + ridge", "anatomical", kind="ridge"),
    ]


VARIANT_KEYS = tuple(v.key for v in variants())
