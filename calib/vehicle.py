"""The vehicle data sheet: what a manufacturer publishes, nothing the calibration must find.

Friction, inertias and the true mass are deliberately absent: they are measured (``calib``) or
estimated (``pipelines``).  ``VehicleDataSheet.from_dict`` takes the parsed TOML (see
``data_samples/vehicle.toml`` and the README's "Formats" section); reading the file is the CLI's job.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from logtools.errors import ConfigError

STANDARD_GRAVITY = 9.80665  # [m/s^2], ISO 80000-3
AIR_DENSITY = 1.2041  # [kg/m^3], dry air at 20 degC and 101.325 kPa


@dataclass(frozen=True)
class VehicleDataSheet:
    """Nominal vehicle data, SI units.

    Attributes:
        name: vehicle designation.
        nominal_mass_kg: curb mass plus driver [kg].
        driven_axle: ``front`` or ``rear``.
        wheelbase_m: [m]. front_axle_to_cg_m: longitudinal CG position behind the front axle [m].
        cg_height_m: [m]. track_width_front_m, track_width_rear_m: [m]. vehicle_width_m: body width [m].
        frontal_area_m2: [m^2]. drag_coefficient: c_d [1].
        steering_ratio: steering-wheel angle / road-wheel angle [1].
        tire_effective_radius_m: r_eff of eq. 4 [m].
        gear_ratios: i_TM of eq. 2 for gears 1..N [1].
        final_drive_ratio: i_FD of eq. 3 [1].
        lockup_gears: gears in which the converter lock-up clutch may close.
        converter_speed_ratio: SR = omega_turbine / omega_engine grid [1], increasing.
        converter_torque_ratio: R_TC(SR) on that grid [1].
        converter_capacity_factor: K(SR) = omega_engine / sqrt(T_pump) [rad/s / sqrt(N*m)].
        engine_idle_speed_rad_s: [rad/s]. engine_max_speed_rad_s: [rad/s].
    """

    name: str
    nominal_mass_kg: float
    driven_axle: Literal["front", "rear"]
    wheelbase_m: float
    front_axle_to_cg_m: float
    cg_height_m: float
    track_width_front_m: float
    track_width_rear_m: float
    vehicle_width_m: float
    frontal_area_m2: float
    drag_coefficient: float
    steering_ratio: float
    tire_effective_radius_m: float
    gear_ratios: tuple[float, ...]
    final_drive_ratio: float
    lockup_gears: tuple[int, ...]
    converter_speed_ratio: tuple[float, ...]
    converter_torque_ratio: tuple[float, ...]
    converter_capacity_factor: tuple[float, ...]
    engine_idle_speed_rad_s: float
    engine_max_speed_rad_s: float

    # ----------------------------------------------------------------- powertrain
    def gear_ratio(self, gear: int) -> float:
        """i_TM of eq. 2 for a forward gear 1..N [1]."""
        if not 1 <= gear <= len(self.gear_ratios):
            raise ValueError(f"gear {gear} is not a forward gear of {self.name} (1..{len(self.gear_ratios)})")
        return self.gear_ratios[gear - 1]

    def overall_ratio(self, gear: int) -> float:
        """i_TM * i_FD, engine-side (turbine) speed over wheel speed in a gear [1]."""
        return self.gear_ratio(gear) * self.final_drive_ratio

    def torque_ratio(self, speed_ratio: np.ndarray | float) -> np.ndarray:
        """R_TC(SR) from the converter's characteristic curve, linear in the table, held at its ends [1]."""
        return np.asarray(np.interp(speed_ratio, self.converter_speed_ratio, self.converter_torque_ratio))

    def capacity_factor(self, speed_ratio: np.ndarray | float) -> np.ndarray:
        """K(SR) [rad/s / sqrt(N*m)]: the pump absorbs T = (omega_E / K)^2."""
        return np.asarray(np.interp(speed_ratio, self.converter_speed_ratio, self.converter_capacity_factor))

    @property
    def aero_drag_area_m2(self) -> float:
        """c_d * A [m^2]."""
        return self.drag_coefficient * self.frontal_area_m2

    # ----------------------------------------------------------------- (de)serialisation
    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str = "vehicle data sheet") -> VehicleDataSheet:
        """Build from the parsed TOML; a missing or mistyped key raises ConfigError naming it."""

        def get(section: str, key: str, kind: type = float) -> Any:
            table = data.get(section)
            if not isinstance(table, Mapping) or key not in table:
                raise ConfigError(f"{source}: missing key '{section}.{key}' (expected {kind.__name__})")
            value = table[key]
            try:
                if kind is tuple:
                    return tuple(float(item) for item in value)
                if kind is int:
                    return int(value)
                return kind(value)
            except (TypeError, ValueError):
                raise ConfigError(
                    f"{source}: key '{section}.{key}' is {value!r}, expected {kind.__name__}"
                ) from None

        sheet = cls(
            name=get("vehicle", "name", str),
            nominal_mass_kg=get("vehicle", "nominal_mass_kg"),
            driven_axle=get("vehicle", "driven_axle", str),
            wheelbase_m=get("geometry", "wheelbase_m"),
            front_axle_to_cg_m=get("geometry", "front_axle_to_cg_m"),
            cg_height_m=get("geometry", "cg_height_m"),
            track_width_front_m=get("geometry", "track_width_front_m"),
            track_width_rear_m=get("geometry", "track_width_rear_m"),
            vehicle_width_m=get("geometry", "vehicle_width_m"),
            frontal_area_m2=get("aero", "frontal_area_m2"),
            drag_coefficient=get("aero", "drag_coefficient"),
            steering_ratio=get("steering", "ratio"),
            tire_effective_radius_m=get("tire", "effective_radius_m"),
            gear_ratios=get("transmission", "gear_ratios", tuple),
            final_drive_ratio=get("transmission", "final_drive_ratio"),
            lockup_gears=tuple(int(g) for g in get("transmission", "lockup_gears", tuple)),
            converter_speed_ratio=get("torque_converter", "speed_ratio", tuple),
            converter_torque_ratio=get("torque_converter", "torque_ratio", tuple),
            converter_capacity_factor=get("torque_converter", "capacity_factor_rad_s_per_sqrt_Nm", tuple),
            engine_idle_speed_rad_s=get("engine", "idle_speed_rad_s"),
            engine_max_speed_rad_s=get("engine", "max_speed_rad_s"),
        )
        sheet._validate(source)
        return sheet

    def _validate(self, source: str) -> None:
        if self.driven_axle not in ("front", "rear"):
            raise ConfigError(f"{source}: vehicle.driven_axle is {self.driven_axle!r}, expected 'front' or 'rear'")
        lengths = {len(self.converter_speed_ratio), len(self.converter_torque_ratio), len(self.converter_capacity_factor)}
        if len(lengths) != 1 or len(self.converter_speed_ratio) < 2:
            raise ConfigError(f"{source}: torque_converter tables must have one common length >= 2, got {sorted(lengths)}")
        if np.any(np.diff(self.converter_speed_ratio) <= 0):
            raise ConfigError(f"{source}: torque_converter.speed_ratio must increase strictly")
        for key in ("nominal_mass_kg", "wheelbase_m", "tire_effective_radius_m", "final_drive_ratio", "frontal_area_m2"):
            if getattr(self, key) <= 0:
                raise ConfigError(f"{source}: {key} must be positive, got {getattr(self, key)}")
        if not self.gear_ratios or any(r <= 0 for r in self.gear_ratios):
            raise ConfigError(f"{source}: transmission.gear_ratios must be a non-empty list of positive ratios")

    def to_dict(self) -> dict[str, Any]:
        """The TOML layout that ``from_dict`` reads."""
        return {
            "vehicle": {"name": self.name, "nominal_mass_kg": self.nominal_mass_kg, "driven_axle": self.driven_axle},
            "geometry": {
                "wheelbase_m": self.wheelbase_m,
                "front_axle_to_cg_m": self.front_axle_to_cg_m,
                "cg_height_m": self.cg_height_m,
                "track_width_front_m": self.track_width_front_m,
                "track_width_rear_m": self.track_width_rear_m,
                "vehicle_width_m": self.vehicle_width_m,
            },
            "aero": {"frontal_area_m2": self.frontal_area_m2, "drag_coefficient": self.drag_coefficient},
            "steering": {"ratio": self.steering_ratio},
            "tire": {"effective_radius_m": self.tire_effective_radius_m},
            "transmission": {
                "gear_ratios": list(self.gear_ratios),
                "final_drive_ratio": self.final_drive_ratio,
                "lockup_gears": list(self.lockup_gears),
            },
            "torque_converter": {
                "speed_ratio": list(self.converter_speed_ratio),
                "torque_ratio": list(self.converter_torque_ratio),
                "capacity_factor_rad_s_per_sqrt_Nm": list(self.converter_capacity_factor),
            },
            "engine": {"idle_speed_rad_s": self.engine_idle_speed_rad_s, "max_speed_rad_s": self.engine_max_speed_rad_s},
        }
