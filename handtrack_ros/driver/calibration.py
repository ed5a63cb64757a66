"""Per-sensor calibration of the 17 IMUs (paper Section 2.1), vectorised over the IMUs.

Each of the three sensors (``acc``, ``gyr``, ``mag``) of each IMU has

* ``bias`` b (3,): offset in SI units of that sensor (m/s^2, rad/s, tesla; for the
  magnetometer this is the hard-iron offset),
* ``scale`` s (3,): per-axis gain correction (dimensionless, > 0),
* ``misalignment`` T (3, 3): axis non-orthogonality correction (identity = orthogonal
  axes; for the magnetometer it may also hold the soft-iron correction),
* ``alignment`` q (4,): unit quaternion ``[w, x, y, z]`` rotating the sensor's
  orthogonalised axes into the IMU frame (the common frame of the three sensors).

A reading u in SI units (counts times the full-scale LSB) is calibrated as::

    y = R(q) T diag(s) (u - b)            (apply)
    u = (R(q) T diag(s))^-1 y + b         (invert; used by the virtual device)

The YAML form (``config/calibration_default.yaml`` is the identity for all 17 IMUs)::

    calibration:
      format_version: 1
      imus:
        forearm:
          acc: {bias: [0, 0, 0], scale: [1, 1, 1],
                misalignment: [[1, 0, 0], [0, 1, 0], [0, 0, 1]], alignment: [1, 0, 0, 0]}
          gyr: {...}
          mag: {...}
        hand: {...}
        F1p: {...}     # ... every entry of SEGMENTS

Every IMU, sensor and field is required; a missing or unknown key is a
:class:`CalibrationError` naming it.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from ..core.model import SEGMENTS
from ..core.quaternion import qnormalize, qto_matrix

__all__ = ['SENSORS', 'FIELDS', 'CalibrationError', 'SensorCalibration', 'Calibration',
           'load_calibration', 'default_calibration_path']

SENSORS: tuple[str, ...] = ('acc', 'gyr', 'mag')
FIELDS: tuple[str, ...] = ('bias', 'scale', 'misalignment', 'alignment')
FORMAT_VERSION = 1
_N = len(SEGMENTS)
_UNITS = {'acc': 'm/s^2', 'gyr': 'rad/s', 'mag': 'T'}


class CalibrationError(ValueError):
    """A calibration description is incomplete, has an unknown key or a bad value."""


@dataclass(frozen=True)
class SensorCalibration:
    """Calibration of one sensor type for all 17 IMUs (arrays indexed by SEGMENTS)."""
    bias: np.ndarray           # (17, 3), SI units of the sensor
    scale: np.ndarray          # (17, 3)
    misalignment: np.ndarray   # (17, 3, 3)
    alignment: np.ndarray      # (17, 4) unit quaternions [w, x, y, z]

    @property
    def matrix(self) -> np.ndarray:
        """(17, 3, 3) combined ``R(q) T diag(s)``."""
        return qto_matrix(self.alignment) @ self.misalignment * self.scale[:, None, :]

    @classmethod
    def identity(cls) -> 'SensorCalibration':
        q = np.zeros((_N, 4))
        q[:, 0] = 1.0
        return cls(np.zeros((_N, 3)), np.ones((_N, 3)), np.tile(np.eye(3), (_N, 1, 1)), q)


class Calibration:
    """Calibration of all sensors of all IMUs; :meth:`apply` and :meth:`invert` work on
    arrays whose last two axes are (17, 3) (any leading axes, e.g. time)."""

    def __init__(self, sensors: Mapping[str, SensorCalibration]) -> None:
        missing = [s for s in SENSORS if s not in sensors]
        if missing:
            raise CalibrationError(f'calibration: missing sensor(s) {", ".join(missing)}')
        self.sensors = dict(sensors)
        self._m = {}
        self._minv = {}
        for s in SENSORS:
            m = self.sensors[s].matrix
            det = np.linalg.det(m)
            bad = np.flatnonzero(np.abs(det) < 1e-6)
            if bad.size:
                raise CalibrationError(f'{SEGMENTS[bad[0]]}.{s}: calibration matrix is singular')
            self._m[s] = m
            self._minv[s] = np.linalg.inv(m)

    @classmethod
    def identity(cls) -> 'Calibration':
        return cls({s: SensorCalibration.identity() for s in SENSORS})

    def _check(self, kind: str, x: np.ndarray) -> np.ndarray:
        if kind not in self._m:
            raise CalibrationError(f'unknown sensor kind {kind!r} (acc, gyr, mag)')
        x = np.asarray(x, dtype=float)
        if x.shape[-2:] != (_N, 3):
            raise CalibrationError(f'{kind}: expected trailing shape ({_N}, 3), got {x.shape}')
        return x

    def apply(self, kind: str, u: np.ndarray) -> np.ndarray:
        """Calibrated SI values ``y = M (u - b)`` from uncalibrated SI values ``u``."""
        u = self._check(kind, u)
        d = u - self.sensors[kind].bias
        return np.einsum('sij,...sj->...si', self._m[kind], d)

    def apply_frame(self, kind: str, u: np.ndarray) -> np.ndarray:
        """:meth:`apply` of one frame, ``u`` a float (17, 3) array (not checked: the
        driver's hot path); the same operations, so the same bits."""
        return np.einsum('sij,sj->si', self._m[kind], u - self.sensors[kind].bias)

    def invert(self, kind: str, y: np.ndarray) -> np.ndarray:
        """Uncalibrated SI values ``u = M^-1 y + b`` (what the sensor reports)."""
        y = self._check(kind, y)
        return np.einsum('sij,...sj->...si', self._minv[kind], y) + self.sensors[kind].bias

    # ------------------------------------------------------------------ YAML
    def to_dict(self) -> dict[str, Any]:
        imus = {}
        for i, seg in enumerate(SEGMENTS):
            imus[seg] = {
                s: {
                    'bias': [float(v) for v in self.sensors[s].bias[i]],
                    'scale': [float(v) for v in self.sensors[s].scale[i]],
                    'misalignment': [[float(v) for v in r]
                                     for r in self.sensors[s].misalignment[i]],
                    'alignment': [float(v) for v in self.sensors[s].alignment[i]],
                } for s in SENSORS
            }
        return {'calibration': {'format_version': FORMAT_VERSION, 'imus': imus}}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], where: str = 'calibration') -> 'Calibration':
        """Build from the mapping described in the module docstring."""
        _keys(d, ('calibration',), where)
        top = d['calibration']
        where = f'{where}.calibration'
        _keys(top, ('format_version', 'imus'), where)
        if top['format_version'] != FORMAT_VERSION:
            raise CalibrationError(f'{where}.format_version: expected {FORMAT_VERSION}, '
                                   f'got {top["format_version"]!r}')
        imus = top['imus']
        _keys(imus, SEGMENTS, f'{where}.imus')
        arrays = {s: {f: [] for f in FIELDS} for s in SENSORS}
        for seg in SEGMENTS:
            entry = imus[seg]
            w_seg = f'{where}.imus.{seg}'
            _keys(entry, SENSORS, w_seg)
            for s in SENSORS:
                w = f'{w_seg}.{s}'
                e = entry[s]
                _keys(e, FIELDS, w)
                bias = _array(e['bias'], (3,), f'{w}.bias')
                scale = _array(e['scale'], (3,), f'{w}.scale')
                if np.any(scale <= 0):
                    raise CalibrationError(f'{w}.scale: factors must be > 0, got {scale}')
                mis = _array(e['misalignment'], (3, 3), f'{w}.misalignment')
                if abs(np.linalg.det(mis)) < 1e-6:
                    raise CalibrationError(f'{w}.misalignment: matrix is singular')
                q = _array(e['alignment'], (4,), f'{w}.alignment')
                if abs(np.linalg.norm(q) - 1.0) > 1e-3:
                    raise CalibrationError(f'{w}.alignment: expected a unit quaternion '
                                           f'[w, x, y, z], norm is {np.linalg.norm(q):.4f}')
                for f, v in zip(FIELDS, (bias, scale, mis, qnormalize(q))):
                    arrays[s][f].append(v)
        return cls({s: SensorCalibration(*(np.array(arrays[s][f]) for f in FIELDS))
                    for s in SENSORS})

    def save(self, path: str | Path) -> None:
        import yaml
        with open(path, 'w', encoding='utf-8') as fh:
            yaml.safe_dump(self.to_dict(), fh, default_flow_style=None, sort_keys=False)


def _keys(d: Any, allowed: Sequence[str] | set[str], where: str) -> None:
    if not isinstance(d, Mapping):
        raise CalibrationError(f'{where}: expected a mapping, got {type(d).__name__}')
    unknown = [k for k in d if k not in allowed]
    if unknown:
        raise CalibrationError(f'{where}: unknown key {unknown[0]!r} '
                               f'(known: {", ".join(sorted(allowed))})')
    missing = [k for k in allowed if k not in d]
    if missing:
        raise CalibrationError(f'{where}: missing key {missing[0]!r}')


def _array(v: Any, shape: tuple[int, ...], where: str) -> np.ndarray:
    try:
        a = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        raise CalibrationError(f'{where}: expected numbers of shape {shape}, got {v!r}') from None
    if a.shape != shape or not np.all(np.isfinite(a)):
        raise CalibrationError(f'{where}: expected finite numbers of shape {shape}, got {v!r}')
    return a


def default_calibration_path() -> Path:
    """``config/calibration_default.yaml`` of the source tree or the installed share."""
    here = Path(__file__).resolve().parents[2] / 'config' / 'calibration_default.yaml'
    if here.exists():
        return here
    try:
        from ament_index_python.packages import get_package_share_directory
        from ament_index_python.packages import PackageNotFoundError
    except ImportError:
        return here
    try:
        share = Path(get_package_share_directory('handtrack_ros'))
    except PackageNotFoundError:
        return here
    return share / 'config' / 'calibration_default.yaml'


def load_calibration(path: str | Path | None = None) -> Calibration:
    """Load a calibration YAML (default: the identity calibration shipped with the package)."""
    import yaml
    p = Path(path) if path else default_calibration_path()
    try:
        with open(p, encoding='utf-8') as fh:
            d = yaml.safe_load(fh)
    except FileNotFoundError:
        raise CalibrationError(f'calibration file not found: {p}') from None
    except yaml.YAMLError as exc:
        raise CalibrationError(f'{p}: not valid YAML ({exc})') from None
    return Calibration.from_dict(d if d is not None else {}, where=str(p))
