"""A sensor's calibration: what is removed from its samples before the filter sees them.

A sensor profile is a TOML file that ``--config`` reads: its ``[filter]`` table holds
:class:`esekf.config.FilterConfig` fields, its ``[sensor]`` table the fields below (written
by ``esekf calibrate``). Applied to a log, the calibration gives

    gyr_cal = gyr - gyr_bias                    (rad/s)
    mag_cal = mag_soft_iron @ (mag - mag_hard_iron)

so the magnetometer then measures the Earth's field on a sphere, in the log's own unit (the
soft-iron matrix keeps the volume of the fitted ellipsoid). The filter uses only the
field's direction and its norm relative to a reference it learns, so the unit does not
matter to it.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from esekf.log import ImuLog

__all__ = ["SensorCalibration", "load_sensor"]

_IDENTITY = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))


@dataclass(frozen=True)
class SensorCalibration:
    gyr_bias: tuple[float, float, float] = (0.0, 0.0, 0.0)  # rad/s, the gyro's output at rest
    mag_hard_iron: tuple[float, float, float] = (0.0, 0.0, 0.0)  # the log's magnetometer unit
    # rows of the 3x3 correction applied after the hard iron is removed (identity: none)
    mag_soft_iron: tuple[tuple[float, float, float], ...] = _IDENTITY

    def __post_init__(self) -> None:
        for name in ("gyr_bias", "mag_hard_iron"):
            v = np.asarray(getattr(self, name), dtype=np.float64)
            if v.shape != (3,) or not np.all(np.isfinite(v)):
                got = getattr(self, name)
                raise ValueError(f"[sensor] {name}: expected three finite numbers, got {got!r}")
            object.__setattr__(self, name, tuple(float(x) for x in v))
        w = np.asarray(self.mag_soft_iron, dtype=np.float64)
        if w.shape != (3, 3) or not np.all(np.isfinite(w)):
            raise ValueError(
                f"[sensor] mag_soft_iron: expected a 3x3 matrix of finite numbers, got {w.tolist()}"
            )
        if abs(np.linalg.det(w)) < 1e-9 * max(1.0, float(np.abs(w).max()) ** 3):
            raise ValueError("[sensor] mag_soft_iron: the matrix is singular")
        object.__setattr__(self, "mag_soft_iron", tuple(tuple(float(x) for x in r) for r in w))

    @property
    def is_identity(self) -> bool:
        return self == SensorCalibration()

    def apply(self, log: ImuLog) -> ImuLog:
        """The log with this calibration removed from its samples (a new log)."""
        if self.is_identity:
            return log
        gyr = log.gyr_b - np.asarray(self.gyr_bias)
        mag = log.mag_b
        if mag is not None:
            W = np.asarray(self.mag_soft_iron)
            mag = (mag - np.asarray(self.mag_hard_iron)) @ W.T
        prov = {**log.provenance, "sensor_calibration": repr(self)}
        return replace(log, gyr_b=gyr, mag_b=mag, provenance=prov)

    def to_toml(self) -> str:
        def vec(v) -> str:
            return "[" + ", ".join(f"{x!r}" for x in v) + "]"

        rows = ", ".join(vec(r) for r in self.mag_soft_iron)
        return (
            "[sensor]\n"
            f"gyr_bias = {vec(self.gyr_bias)}  # rad/s, subtracted from the gyro\n"
            f"mag_hard_iron = {vec(self.mag_hard_iron)}  # the log's magnetometer unit\n"
            f"mag_soft_iron = [{rows}]  # applied after the hard iron\n"
        )

    @classmethod
    def from_dict(cls, d: dict[str, Any], *, source: str = "[sensor]") -> SensorCalibration:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(
                f"{source}: unknown [sensor] key(s) {', '.join(unknown)}; known: {', '.join(sorted(known))}"
            )
        try:
            return cls(**d)
        except (TypeError, ValueError) as e:
            raise ValueError(f"{source}: {e}") from None


def load_sensor(path: str | Path) -> SensorCalibration | None:
    """The ``[sensor]`` table of a profile, or None when it has none."""
    from esekf.config import read_toml

    path = Path(path)
    table = read_toml(path).get("sensor")
    if table is None:
        return None
    if not isinstance(table, dict):
        raise ValueError(f"{path}: [sensor] must be a table")
    return SensorCalibration.from_dict(table, source=str(path))
