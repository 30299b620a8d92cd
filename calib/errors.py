"""The calib error family: bad or insufficient calibration input, said in one line."""

from __future__ import annotations


class CalibrationError(ValueError):
    """The logs cannot support the requested calibration (missing manoeuvres, impossible fit...)."""
