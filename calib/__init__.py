"""Field calibration of the powertrain (paper section 3): road load and friction loss (eq. 6),
equivalent inertia (eq. 7).  Pure computation on DataFrames and dataclasses; no file I/O."""

from calib.errors import CalibrationError
from calib.results import (
    FrictionCalibration,
    GearFriction,
    GearInertia,
    InertiaCalibration,
    RoadLoad,
)
from calib.vehicle import VehicleDataSheet

__all__ = [
    "CalibrationError",
    "FrictionCalibration",
    "GearFriction",
    "GearInertia",
    "InertiaCalibration",
    "RoadLoad",
    "VehicleDataSheet",
]
