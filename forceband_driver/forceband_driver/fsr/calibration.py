"""Per-sensor FSR calibration: ADC counts <-> newtons from one piecewise-linear table per sensor.

The same table converts both ways (the driver: ADC -> N; the emulator: N -> ADC), so the curve
is defined once, in config/fsr_calibration.yaml. Tables must be strictly increasing in both
columns (an FSR's conductance rises monotonically with force); beyond the last point the sensor
saturates and the curve is held flat.
"""
import dataclasses
import pathlib

import numpy as np
import yaml

from forceband_driver.mcu.framing import ADC_MAX
from forceband_driver.schema import FINGERS


@dataclasses.dataclass(frozen=True)
class SensorCurve:
    sensor_id: str
    finger: str
    adc: np.ndarray
    newtons: np.ndarray


class FsrCalibration:
    """Five curves in FINGERS order."""

    def __init__(self, curves):
        self.curves = tuple(curves)

    @classmethod
    def from_yaml(cls, path) -> "FsrCalibration":
        path = pathlib.Path(path)
        try:
            document = yaml.safe_load(path.read_text())
        except (OSError, yaml.YAMLError) as error:
            raise ValueError(f"cannot read FSR calibration {path}: {error}") from None
        by_finger = {}
        for entry in (document or {}).get("sensors", []):
            finger = entry.get("finger")
            adc = np.asarray(entry.get("adc", []), dtype=np.float64)
            newtons = np.asarray(entry.get("newtons", []), dtype=np.float64)
            if finger not in FINGERS:
                raise ValueError(f"{path}: sensor {entry.get('id')!r} has finger {finger!r}, expected one of {FINGERS}")
            if len(adc) < 2 or len(adc) != len(newtons):
                raise ValueError(f"{path}: sensor {entry.get('id')!r} needs equally long adc and newtons lists (>= 2 points)")
            if np.any(np.diff(adc) <= 0) or np.any(np.diff(newtons) <= 0):
                raise ValueError(f"{path}: sensor {entry.get('id')!r}: adc and newtons must both strictly increase")
            if adc[0] < 0 or adc[-1] > ADC_MAX or newtons[0] < 0:
                raise ValueError(f"{path}: sensor {entry.get('id')!r}: adc must lie in 0..{ADC_MAX}, newtons >= 0")
            by_finger[finger] = SensorCurve(str(entry.get("id")), finger, adc, newtons)
        missing = [finger for finger in FINGERS if finger not in by_finger]
        if missing:
            raise ValueError(f"{path}: no calibration for {missing}")
        return cls(by_finger[finger] for finger in FINGERS)

    @property
    def sensor_ids(self):
        return tuple(curve.sensor_id for curve in self.curves)

    def to_newtons(self, adc: np.ndarray) -> np.ndarray:
        """(n, 5) ADC counts -> (n, 5) float32 newtons."""
        adc = np.asarray(adc, dtype=np.float64)
        return np.stack([np.interp(adc[:, k], c.adc, c.newtons) for k, c in enumerate(self.curves)],
                        axis=1).astype(np.float32)

    def to_adc(self, newtons: np.ndarray) -> np.ndarray:
        """(n, 5) newtons -> (n, 5) integer ADC counts (what the sensor would read)."""
        newtons = np.asarray(newtons, dtype=np.float64)
        return np.stack([np.rint(np.interp(newtons[:, k], c.newtons, c.adc)) for k, c in enumerate(self.curves)],
                        axis=1).astype(np.int64)
