"""The rows of `forceband ablate`, without heavy imports so the CLI can offer them as choices."""
from dataclasses import dataclass

CHANNEL_SUBSETS = {
    4: ("EPL", "ED", "FDS", "FCR"),
    2: ("ED", "FDS"),
    1: ("ED",),
}
"""Masks of the anatomical layout in the spirit of the paper's baselines: one dorsal channel (extensor
digitorum), an opposing extensor/flexor pair, and four channels around the wrist."""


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
