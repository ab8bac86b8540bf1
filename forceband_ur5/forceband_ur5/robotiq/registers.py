"""Robotiq 2F registers in physical units: position counts <-> aperture (a two-point calibration), speed and
force settings <-> mm/s and N (linear over the 2F-85's ranges, Robotiq 2F-85 manual)."""
from dataclasses import dataclass

from forceband_ur5.world.gripper import FORCE_RANGE_N, SPEED_RANGE_MM_S, STROKE_MM

REGISTER_MAX = 255
STATUS_RESET, STATUS_ACTIVATING, STATUS_ACTIVE = 0, 1, 3
"""gSTA values: in reset, activation in progress, activation complete."""


def _count(value: float, low: float, high: float) -> int:
    fraction = (min(max(value, low), high) - low) / (high - low)
    return int(round(fraction * REGISTER_MAX))


def speed_count(speed_mm_s: float) -> int:
    return _count(speed_mm_s, *SPEED_RANGE_MM_S)


def speed_mm_s(count: int) -> float:
    return SPEED_RANGE_MM_S[0] + (SPEED_RANGE_MM_S[1] - SPEED_RANGE_MM_S[0]) * count / REGISTER_MAX


def force_count(force_n: float) -> int:
    return _count(force_n, *FORCE_RANGE_N)


def force_limit_n(count: int) -> float:
    return FORCE_RANGE_N[0] + (FORCE_RANGE_N[1] - FORCE_RANGE_N[0]) * count / REGISTER_MAX


@dataclass(frozen=True)
class PositionCalibration:
    """Two measured points of the jaw: position count -> aperture in mm (linear between them).
    Measure them with calipers at the fully open and the fully closed command of your gripper."""
    open_count: int = 0
    open_mm: float = STROKE_MM
    closed_count: int = REGISTER_MAX
    closed_mm: float = 0.0

    def __post_init__(self):
        if not (0 <= self.open_count <= REGISTER_MAX and 0 <= self.closed_count <= REGISTER_MAX):
            raise ValueError(f"calibration counts must be within 0..{REGISTER_MAX}")
        if self.open_count >= self.closed_count or self.open_mm <= self.closed_mm:
            raise ValueError("calibration needs open_count < closed_count and open_mm > closed_mm "
                             f"(got {self.open_count}->{self.open_mm} mm, {self.closed_count}->{self.closed_mm} mm)")

    def aperture_mm(self, count: int) -> float:
        fraction = (count - self.open_count) / (self.closed_count - self.open_count)
        return self.open_mm + fraction * (self.closed_mm - self.open_mm)

    def count(self, aperture_mm: float) -> int:
        fraction = (self.open_mm - aperture_mm) / (self.open_mm - self.closed_mm)
        value = self.open_count + fraction * (self.closed_count - self.open_count)
        return int(round(min(max(value, self.open_count), self.closed_count)))
