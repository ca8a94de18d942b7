"""Which calibration each vehicle class uses: the shipped one, unless the operator supplies one.

``ADHESION_CALIBRATION`` (or ``--calibration``) names files written by ``adhesion calibrate``;
each replaces the shipped calibration of the vehicle class it was fitted for, in every command.
"""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path

from estimator.estimation.calibration import CalibrationError
from estimator.estimation.calibration_set import CalibrationSet


class CalibrationFileError(ValueError):
    """A calibration file that cannot be used (one line)."""


def read_calibration(path: str | Path) -> CalibrationSet:
    path = Path(path)
    if not path.is_file():
        raise CalibrationFileError(f"{path}: no such calibration file")
    try:
        return CalibrationSet.from_json(json.loads(path.read_text(encoding="utf-8")))
    except (json.JSONDecodeError, UnicodeDecodeError, RecursionError):  # RecursionError: nested past the parser's stack
        raise CalibrationFileError(f"{path}: not a JSON calibration file") from None
    except CalibrationError as exc:
        raise CalibrationFileError(f"{path}: {exc}") from None


def shipped_calibration(vehicle_class: str) -> CalibrationSet | None:
    resource = resources.files("backend.data").joinpath("calibration", f"{vehicle_class}.json")
    if not resource.is_file():
        return None
    return CalibrationSet.from_json(json.loads(resource.read_text(encoding="utf-8")))


class Calibrations:
    """The calibration per vehicle class for this process."""

    def __init__(self, overrides: list[CalibrationSet] | None = None) -> None:
        self._overrides = {c.vehicle_class: c for c in overrides or []}
        self._shipped: dict[str, CalibrationSet | None] = {}

    @classmethod
    def from_paths(cls, paths: list[Path]) -> Calibrations:
        return cls([read_calibration(p) for p in paths])

    def for_class(self, vehicle_class: str) -> CalibrationSet | None:
        if vehicle_class in self._overrides:
            return self._overrides[vehicle_class]
        if vehicle_class not in self._shipped:
            self._shipped[vehicle_class] = shipped_calibration(vehicle_class)
        return self._shipped[vehicle_class]
