"""Calibration results: the contract between ``calib`` (writes) and replay / ESP (read).

Frozen dataclasses with ``to_dict``/``from_dict`` mirroring the TOML files ``calib friction`` and
``calib inertia`` write.  Units are in every field name of the file format and in the docstrings.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np

from logtools.errors import ConfigError


@dataclass(frozen=True, kw_only=True)
class RoadLoad:
    """Coast-down road load ``F_RL(v) = A + B v + C v^2`` (SAE J2263 / J1263 form) at ``reference_mass_kg``.

    A and B are the rolling (tire) part and scale with mass; C is the aerodynamic part and does
    not, so that a heavier vehicle is not mistaken for more friction.

    Attributes:
        a_N: A [N]. b_N_per_mps: B [N/(m/s)]. c_N_per_mps2: C [N/(m/s)^2].
        reference_mass_kg: the test mass of the coast-downs [kg].
        a_std_N, b_std_N_per_mps, c_std_N_per_mps2: standard errors of the fit.
        n_segments: coast-down segments used. duration_s: their total time span [s].
        ab_cov [N^2/(m/s)], ac_cov [N^2/(m/s)^2], bc_cov [N^2/(m/s)^3]: covariances of the fit.
    """

    a_N: float
    b_N_per_mps: float
    c_N_per_mps2: float
    reference_mass_kg: float
    a_std_N: float = float("nan")
    b_std_N_per_mps: float = float("nan")
    c_std_N_per_mps2: float = float("nan")
    n_segments: int = 0
    duration_s: float = 0.0
    # Off-diagonal covariances of the fit (added by calib; NaN when unknown).
    ab_cov: float = float("nan")
    ac_cov: float = float("nan")
    bc_cov: float = float("nan")

    def rolling_force(self, speed_mps: np.ndarray | float, mass_kg: float | None = None) -> np.ndarray:
        """Mass-proportional part (A + B v) m / m_ref [N]; speed [m/s], mass [kg] (default: reference)."""
        scale = 1.0 if mass_kg is None else mass_kg / self.reference_mass_kg
        return (self.a_N + self.b_N_per_mps * np.asarray(speed_mps, dtype=float)) * scale

    def aero_force(self, speed_mps: np.ndarray | float) -> np.ndarray:
        """Aerodynamic part C v^2 [N]; speed [m/s]."""
        speed = np.asarray(speed_mps, dtype=float)
        return self.c_N_per_mps2 * speed * speed

    def force(self, speed_mps: np.ndarray | float, mass_kg: float | None = None) -> np.ndarray:
        """Total road load [N] at speed [m/s] and mass [kg] (default: the reference mass)."""
        return self.rolling_force(speed_mps, mass_kg) + self.aero_force(speed_mps)


@dataclass(frozen=True, kw_only=True)
class GearFriction:
    """Powertrain friction loss in one gear as a force at the wheels (eq. 6 of the paper minus road load).

    Attributes:
        gear: forward gear 1..N.
        speed_mps: speeds at which the loss was measured [m/s], increasing.
        force_N: friction loss at those speeds [N].
        std_N: its standard error [N].
        n_segments: cruise segments used. duration_s: their total time [s].
        torque_ratio: the converter's R_TC in those cruises [1] (1 locked), per speed: the friction
            contains the engine-side drag (oil pump) multiplied by it; empty if unknown.
        modelled: per speed, True where the value comes from the gearbox loss model fitted across
            the measured gears (``calib.friction.GearboxLossModel``), not from a cruise in this gear
            at this speed; empty: all measured.
    """

    gear: int
    speed_mps: tuple[float, ...]
    force_N: tuple[float, ...]
    std_N: tuple[float, ...]
    n_segments: int = 0
    duration_s: float = 0.0
    torque_ratio: tuple[float, ...] = ()
    modelled: tuple[bool, ...] = ()

    def force(self, speed_mps: np.ndarray | float) -> np.ndarray:
        """Friction loss [N] at speed [m/s]: linear between the table's speeds (measured and
        modelled), held beyond its ends (which ``calib friction`` puts at the gear's speed limits)."""
        return np.asarray(np.interp(speed_mps, self.speed_mps, self.force_N))

    def is_modelled(self, index: int) -> bool:
        """Whether point ``index`` comes from the loss model rather than a cruise."""
        return bool(self.modelled[index]) if self.modelled else False

    def measured(self) -> GearFriction:
        """The same gear with only its measured (cruise) points."""
        keep = [i for i in range(len(self.speed_mps)) if not self.is_modelled(i)]
        ratio = self.torque_ratio if len(self.torque_ratio) == len(self.speed_mps) else ()
        return GearFriction(gear=self.gear, speed_mps=tuple(self.speed_mps[i] for i in keep),
                            force_N=tuple(self.force_N[i] for i in keep), std_N=tuple(self.std_N[i] for i in keep),
                            n_segments=self.n_segments, duration_s=self.duration_s,
                            torque_ratio=tuple(ratio[i] for i in keep) if ratio else ())

    @property
    def measured_speed_range_mps(self) -> tuple[float, float] | None:
        """(lowest, highest) speed measured by a cruise in this gear [m/s]; None if none was."""
        measured = [v for i, v in enumerate(self.speed_mps) if not self.is_modelled(i)]
        return (min(measured), max(measured)) if measured else None


@dataclass(frozen=True)
class SourceFile:
    """An input log: its path as given and its SHA-256."""

    path: str
    sha256: str


@dataclass(frozen=True, kw_only=True)
class FrictionCalibration:
    """Result of ``calib friction``: road load plus friction loss per gear."""

    road_load: RoadLoad
    gears: tuple[GearFriction, ...]
    sources: tuple[SourceFile, ...] = field(default_factory=tuple)
    # Added by calib: the logged engine torque / true torque the calibration found (from the
    # converter's capacity factor) and divided out; readers of the logged torque divide by it too.
    engine_torque_gain: float = 1.0
    engine_torque_gain_std: float = float("nan")
    # Added by calib: the accelerometer's offset [m/s^2] from cruise run pairs driven both ways
    # (mean of accelerometer - wheel-speed dv/dt; grade cancels), its standard error and its
    # spread from log to log (temperature drift); readers of the accelerometer subtract the offset.
    accelerometer_offset_mps2: float = 0.0
    accelerometer_offset_std_mps2: float = float("nan")
    accelerometer_offset_log_std_mps2: float = float("nan")
    # What could not be calibrated is said so: an uncalibrated offset is 0 with the std a production
    # sensor leaves, an uncalibrated torque gain 1 with its prior std; the replay widens its stated
    # uncertainty by these.  The loss model: (c0 [N m], c1 [N m/(rad/s)], c2 [1]) of
    # T_loss = c0 + c1 omega_in + c2 |T_in| at the gearbox input, fitted across the measured gears.
    accelerometer_offset_calibrated: bool = True
    accelerometer_offset_method: str = ""
    engine_torque_gain_calibrated: bool = True
    loss_model: tuple[float, float, float] = (float("nan"), float("nan"), float("nan"))

    def gear_friction(self, gear: int) -> GearFriction:
        for entry in self.gears:
            if entry.gear == gear:
                return entry
        calibrated = sorted(entry.gear for entry in self.gears)
        raise KeyError(f"gear {gear} has no friction calibration (calibrated gears: {calibrated})")

    def friction_force(self, gear: int, speed_mps: np.ndarray | float) -> np.ndarray:
        """Friction loss [N] in ``gear`` at speed [m/s]."""
        return self.gear_friction(gear).force(speed_mps)

    def total_resistance(self, gear: int, speed_mps: np.ndarray | float, mass_kg: float) -> np.ndarray:
        """R_total of eq. 6 [N]: road load at ``mass_kg`` plus the gear's friction loss."""
        return self.road_load.force(speed_mps, mass_kg) + self.friction_force(gear, speed_mps)

    def to_dict(self) -> dict[str, Any]:
        return {
            "road_load": _dataclass_dict(self.road_load),
            "engine_torque_gain": self.engine_torque_gain,
            "engine_torque_gain_std": self.engine_torque_gain_std,
            "accelerometer_offset_mps2": self.accelerometer_offset_mps2,
            "accelerometer_offset_std_mps2": self.accelerometer_offset_std_mps2,
            "accelerometer_offset_log_std_mps2": self.accelerometer_offset_log_std_mps2,
            "accelerometer_offset_calibrated": self.accelerometer_offset_calibrated,
            "accelerometer_offset_method": self.accelerometer_offset_method,
            "engine_torque_gain_calibrated": self.engine_torque_gain_calibrated,
            "loss_model": list(self.loss_model),
            "gear": [_dataclass_dict(entry) for entry in self.gears],
            "source": [_dataclass_dict(source) for source in self.sources],
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str = "friction calibration") -> FrictionCalibration:
        try:
            road_load = RoadLoad(**_known(RoadLoad, data["road_load"]))
            gears = tuple(
                GearFriction(
                    gear=int(g["gear"]),
                    speed_mps=tuple(map(float, g["speed_mps"])),
                    force_N=tuple(map(float, g["force_N"])),
                    std_N=tuple(map(float, g["std_N"])),
                    n_segments=int(g.get("n_segments", 0)),
                    duration_s=float(g.get("duration_s", 0.0)),
                    torque_ratio=tuple(map(float, g.get("torque_ratio", ()))),
                    modelled=tuple(bool(flag) for flag in g.get("modelled", ())),
                )
                for g in data.get("gear", [])
            )
            sources = tuple(SourceFile(**_known(SourceFile, s)) for s in data.get("source", []))
            gain = float(data.get("engine_torque_gain", 1.0))
            gain_std = float(data.get("engine_torque_gain_std", float("nan")))
            offsets: dict[str, Any] = {key: float(data.get(key, default)) for key, default in (
                ("accelerometer_offset_mps2", 0.0), ("accelerometer_offset_std_mps2", float("nan")),
                ("accelerometer_offset_log_std_mps2", float("nan")))}
            flags: dict[str, Any] = {key: bool(data.get(key, True)) for key in ("accelerometer_offset_calibrated",
                                                                 "engine_torque_gain_calibrated")}
            loss = tuple(float(v) for v in data.get("loss_model", (float("nan"),) * 3))
            if len(loss) != 3:
                raise ValueError("loss_model must hold three numbers")
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise ConfigError(f"{source}: not a friction calibration ({exc})") from None
        required = {"road_load.a_N": road_load.a_N, "road_load.b_N_per_mps": road_load.b_N_per_mps,
                    "road_load.c_N_per_mps2": road_load.c_N_per_mps2,
                    "road_load.reference_mass_kg": road_load.reference_mass_kg, "engine_torque_gain": gain,
                    "accelerometer_offset_mps2": offsets["accelerometer_offset_mps2"]}
        # the values the replay computes with must be finite; a statistic (std, R^2) may be NaN: not known
        for key in ("force_N", "speed_mps"):
            required |= {f"gear {g.gear} {key}[{i}]": v for g in gears for i, v in enumerate(getattr(g, key))}
        _require_finite(required, source)
        if road_load.reference_mass_kg <= 0 or gain <= 0:
            raise ConfigError(f"{source}: road_load.reference_mass_kg and engine_torque_gain must be positive")
        return cls(road_load=road_load, gears=gears, sources=sources, engine_torque_gain=gain,
                   engine_torque_gain_std=gain_std, **offsets, **flags,
                   accelerometer_offset_method=str(data.get("accelerometer_offset_method", "")),
                   loss_model=loss)  # type: ignore[arg-type]


@dataclass(frozen=True, kw_only=True)
class GearInertia:
    """Equivalent powertrain inertia in one gear (eq. 7 of the paper), as a mass at the wheels.

    Attributes:
        gear: forward gear 1..N.
        equivalent_mass_kg: J_eq / r_eff^2 [kg].
        std_kg: its standard error [kg].
        r_squared: coefficient of determination of the T_I-on-a_x regression [1] (linearity check).
        n_windows: constant-acceleration windows used. duration_s: their total time [s].
        equivalent_mass_engine_out_kg: the same regression with eq. 1 explicit (T_Eout = T_Ein -
            J_E domega_E/dt, J_E of ``InertiaCalibration.engine_inertia_kg_m2``): the parts behind
            the engine reflected to the wheel [kg]; NaN when J_E was not calibrated.
        std_engine_out_kg: its standard error [kg]. r_squared_engine_out: its R^2 [1].
        equivalent_mass_per_kg: d m_eq / d m [1] from runs at two or more masses: a loss that grows
            with the transmitted torque makes the equivalent mass grow with the vehicle mass,
            m_eq(m) = equivalent_mass_kg + equivalent_mass_per_kg (m - reference_mass_kg); 0 when the
            runs were at one mass. equivalent_mass_engine_out_per_kg: the same for the engine-out mass.
        modelled: True for a gear without constant-acceleration runs, whose masses come from the
            rotating-inertia model fitted across the calibrated gears (``calib.inertia.model_missing_gears``).
        friction_slope_N_per_mps: the friction's error along the ramps [N/(m/s)], fitted with m_eq
            when the ramps have a steady stretch only before them (``calib.inertia.regress_inertia_speed_term``):
            the friction in this gear is ``friction.friction_force(v) + friction_correction_N(v)``.
        friction_slope_from_mps, friction_slope_to_mps: the speeds it was measured between [m/s]
            (the hinge: the ramps' steady start or the last cruise speed, and their top speed); 0 when not
            measured.
    """

    gear: int
    equivalent_mass_kg: float
    std_kg: float
    r_squared: float = float("nan")
    n_windows: int = 0
    duration_s: float = 0.0
    # Added by calib (eq. 1 explicit); NaN in files written before.
    equivalent_mass_engine_out_kg: float = float("nan")
    std_engine_out_kg: float = float("nan")
    r_squared_engine_out: float = float("nan")
    equivalent_mass_per_kg: float = 0.0
    equivalent_mass_engine_out_per_kg: float = 0.0
    modelled: bool = False
    friction_slope_N_per_mps: float = 0.0
    friction_slope_from_mps: float = 0.0
    friction_slope_to_mps: float = 0.0

    def friction_correction_N(self, speed_mps: np.ndarray | float) -> np.ndarray:
        """Friction error measured along the ramps at ``speed_mps`` [N]: the slope times the speed above
        the ramps' steady start, held beyond their top speed; 0 where not measured."""
        speed = np.asarray(speed_mps, dtype=float)
        low, high = self.friction_slope_from_mps, self.friction_slope_to_mps
        if not (self.friction_slope_N_per_mps and np.isfinite(low) and np.isfinite(high) and high > low):
            return np.zeros_like(speed)
        return self.friction_slope_N_per_mps * (np.clip(speed, low, high) - low)


@dataclass(frozen=True, kw_only=True)
class InertiaCalibration:
    """Result of ``calib inertia``.

    Attributes:
        gears: per-gear equivalent inertia.
        reference_mass_kg: the known vehicle mass during the runs [kg].
        torque_lag_s: estimated delay of the engine-torque signal relative to acceleration [s]
            (positive: torque arrives later); with T_Ein standing for T_Eout (the lumped model) it
            is an effective lag that includes the converter's response.
        sources: input logs.
        engine_inertia_kg_m2: J_E of eq. 1 [kg m^2] from the converter relation
            (``calib.engine``); NaN when not calibrated. engine_inertia_std_kg_m2: its std.
        engine_torque_lag_s: delay of the torque signal behind the engine speed found with J_E [s];
            the torque lag to use with eq. 1 explicit (T_Eout, equivalent_mass_engine_out_kg).
        engine_drag_Nm: T_0 of the J_E fit [N m]: the engine-side drag before the converter (the
            transmission's oil pump), which the converter multiplies by R_TC like the engine torque.
        turbine_lag_s: the turbine speed's delay behind the engine speed that the J_E fit undid [s]
            (``calib.engine.estimate_turbine_lag``; 0 when not measured). turbine_lag_std_s: its std
            [s], part of ``engine_inertia_std_kg_m2`` and of the engine-out masses' std.
        tire_slip_stiffness_per_load: C of the tyres' traction slip s = F_x / (C F_z) [1], fitted on an
            all-wheel-drive car's ramps (``calib.inertia.estimate_slip_stiffness``) and taken out of its
            wheel speeds in calibration and replay alike; 0: not fitted (a free axle gives the speed).
    """

    gears: tuple[GearInertia, ...]
    reference_mass_kg: float
    torque_lag_s: float = 0.0
    sources: tuple[SourceFile, ...] = field(default_factory=tuple)
    engine_inertia_kg_m2: float = float("nan")
    engine_inertia_std_kg_m2: float = float("nan")
    engine_torque_lag_s: float = 0.0
    engine_drag_Nm: float = 0.0
    turbine_lag_s: float = 0.0
    turbine_lag_std_s: float = float("nan")
    tire_slip_stiffness_per_load: float = 0.0

    def gear_inertia(self, gear: int) -> GearInertia:
        for entry in self.gears:
            if entry.gear == gear:
                return entry
        calibrated = sorted(entry.gear for entry in self.gears)
        raise KeyError(f"gear {gear} has no inertia calibration (calibrated gears: {calibrated})")

    def equivalent_mass(self, gear: int) -> float:
        """J_eq / r_eff^2 in ``gear`` [kg]."""
        return self.gear_inertia(gear).equivalent_mass_kg

    def equivalent_mass_engine_out(self, gear: int) -> float:
        """Engine-out equivalent mass in ``gear`` [kg] (eq. 7 with eq. 1 explicit); NaN if not calibrated."""
        return self.gear_inertia(gear).equivalent_mass_engine_out_kg

    @property
    def has_engine_inertia(self) -> bool:
        """J_E and every gear's engine-out equivalent mass are calibrated (eq. 1 can be explicit)."""
        return bool(np.isfinite(self.engine_inertia_kg_m2)) and all(
            np.isfinite(g.equivalent_mass_engine_out_kg) for g in self.gears)

    def to_dict(self) -> dict[str, Any]:
        return {
            "reference_mass_kg": self.reference_mass_kg,
            "torque_lag_s": self.torque_lag_s,
            "engine_inertia_kg_m2": self.engine_inertia_kg_m2,
            "engine_inertia_std_kg_m2": self.engine_inertia_std_kg_m2,
            "engine_torque_lag_s": self.engine_torque_lag_s,
            "engine_drag_Nm": self.engine_drag_Nm,
            "turbine_lag_s": self.turbine_lag_s,
            "turbine_lag_std_s": self.turbine_lag_std_s,
            **({"tire_slip_stiffness_per_load": self.tire_slip_stiffness_per_load}
               if self.tire_slip_stiffness_per_load > 0 else {}),
            "gear": [_dataclass_dict(entry) for entry in self.gears],
            "source": [_dataclass_dict(source) for source in self.sources],
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str = "inertia calibration") -> InertiaCalibration:
        try:
            gears = tuple(_unsloped(_typed(GearInertia, g)) for g in data["gear"])
            sources = tuple(SourceFile(**_known(SourceFile, s)) for s in data.get("source", []))
            calibration = cls(
                gears=gears,
                reference_mass_kg=float(data["reference_mass_kg"]),
                torque_lag_s=float(data.get("torque_lag_s", 0.0)),
                sources=sources,
                engine_inertia_kg_m2=float(data.get("engine_inertia_kg_m2", float("nan"))),
                engine_inertia_std_kg_m2=float(data.get("engine_inertia_std_kg_m2", float("nan"))),
                engine_torque_lag_s=float(data.get("engine_torque_lag_s", 0.0)),
                engine_drag_Nm=float(data.get("engine_drag_Nm", 0.0)),
                turbine_lag_s=float(data.get("turbine_lag_s", 0.0)),
                turbine_lag_std_s=float(data.get("turbine_lag_std_s", float("nan"))),
                tire_slip_stiffness_per_load=float(data.get("tire_slip_stiffness_per_load", 0.0)),
            )
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise ConfigError(f"{source}: not an inertia calibration ({exc})") from None
        required = {"reference_mass_kg": calibration.reference_mass_kg, "torque_lag_s": calibration.torque_lag_s,
                    "engine_torque_lag_s": calibration.engine_torque_lag_s, "engine_drag_Nm": calibration.engine_drag_Nm,
                    "turbine_lag_s": calibration.turbine_lag_s}
        for g in gears:
            # NaN means "not calibrated" only where it can: the engine-out masses without J_E; a
            # statistic (std, R^2) may be NaN: not known
            keys = [item.name for item in fields(GearInertia)
                    if item.name not in ("gear", "modelled", "equivalent_mass_engine_out_kg")
                    and "std" not in item.name and not item.name.startswith("r_squared")]
            if np.isfinite(calibration.engine_inertia_kg_m2):
                keys += ["equivalent_mass_engine_out_kg"]
            required |= {f"gear {g.gear} {key}": getattr(g, key) for key in keys}
        _require_finite(required, source)
        engine_out = [g.equivalent_mass_engine_out_kg for g in gears]
        if any(isinstance(v, float) and np.isnan(v) for v in engine_out) and not all(
                isinstance(v, float) and np.isnan(v) for v in engine_out):
            raise ConfigError(f"{source}: equivalent_mass_engine_out_kg is NaN in some gears and not in others "
                              "(all NaN: J_E not calibrated; else all finite)")
        if calibration.reference_mass_kg <= 0:
            raise ConfigError(f"{source}: reference_mass_kg must be positive, got {calibration.reference_mass_kg}")
        return calibration


def _unsloped(entry: GearInertia) -> GearInertia:
    """Without a friction-error slope its speed range means nothing: 0 (a NaN there is read as 0)."""
    if entry.friction_slope_N_per_mps == 0 and (entry.friction_slope_from_mps or entry.friction_slope_to_mps):
        return replace(entry, friction_slope_from_mps=0.0, friction_slope_to_mps=0.0)
    return entry


def _typed(cls: type, data: Mapping[str, Any]) -> Any:
    """``cls(**data)`` with each value checked against its field's type (bool, int or float; other
    fields pass as they are): a wrong type is a ``ValueError`` (the reader turns it into a one-line
    ``ConfigError`` naming the file), never a silent NaN or a string where the replay computes."""
    values = _known(cls, data)
    for item in fields(cls):
        if item.name not in values:
            continue
        value, kind = values[item.name], str(item.type)
        where = f"{cls.__name__} {item.name}"  # the caller's error names the file
        if kind == "bool":
            if not isinstance(value, bool):
                raise ValueError(f"{where} is {value!r}, expected true or false")
        elif kind in ("int", "float"):
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"{where} is {value!r}, expected a number")
            if kind == "int":
                if not float(value).is_integer():
                    raise ValueError(f"{where} is {value!r}, expected a whole number")
                values[item.name] = int(value)
    return cls(**values)


def _require_finite(values: Mapping[str, float], source: str) -> None:
    """One line naming the first key whose value is NaN or infinite (a calibration file must not
    carry a silent NaN into the replay)."""
    for key, value in values.items():
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
            raise ConfigError(f"{source}: {key} is {value!r}, expected a finite number")


def _dataclass_dict(obj: Any) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name in obj.__dataclass_fields__:
        value = getattr(obj, name)
        out[name] = list(value) if isinstance(value, tuple) else value
    return out


def _known(cls: type, data: Mapping[str, Any]) -> dict[str, Any]:
    """Keep the keys ``cls`` has (extra keys in a file, such as comments-as-data, are ignored)."""
    if not isinstance(data, Mapping):
        raise ValueError(f"expected a table, got {data!r}")
    names = {item.name for item in fields(cls)}
    return {key: value for key, value in data.items() if key in names}
