"""Eq. 1 made explicit: the engine's own inertia J_E per log, and the engine-out equivalent mass.

The inertia calibration of eq. 7 (``calib inertia``) lumps everything rotating into one equivalent
mass per gear, measured in constant-acceleration runs where the engine accelerates steadily.  With
the converter slipping, the engine does not follow the wheels: in a launch its speed flares and
then holds while the turbine catches up, so the torque its inertia takes (``J_E dw_E/dt``, eq. 1)
is not ``m_eq a_x``.  Here the engine's part is taken out explicitly:

- ``J_E`` by the converter relation (``model.engine_inertia_fit``): the engine torque beyond what
  the pump absorbs, ``(omega_E / K(SR))^2``, accelerates ``J_E``; fitted on every log it is
  applied to (calibration run or drive), the runs' median as fallback;
- the engine-out equivalent mass per gear from the same constant-acceleration windows calib uses
  (``calib.segments.find_constant_accelerations``), eq. 7 with ``T_Eout = T_Ein - J_E dw_E/dt``:
  ``T_I / r_eff = F_w,out - R_total(v, m) - m a_meas = m_eo a_x + c`` at the known mass ``m``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from calib.results import FrictionCalibration, GearInertia, InertiaCalibration
from calib.vehicle import VehicleDataSheet
from pipelines.estimation.base import EstimationError
from pipelines.estimation.model import ModelOptions, build_regression, engine_inertia_fit


@dataclass(frozen=True)
class EngineOutInertia:
    """Engine-out equivalent mass per gear (eq. 7 with eq. 1 explicit) and the engine inertia used.

    Attributes:
        engine_inertia_kg_m2: median J_E of the runs [kg m^2] (the replay's fallback).
        gears: per gear (gear, m_eo [kg], std [kg], intercept c [N], windows).
    """

    engine_inertia_kg_m2: float
    gears: tuple[tuple[int, float, float, float, int], ...]

    def to_dict(self) -> dict:
        """The TOML layout (``engine_inertia.toml`` that ``pipelines replay`` writes)."""
        return {
            "engine_inertia_kg_m2": self.engine_inertia_kg_m2,
            "gear": [{"gear": g, "equivalent_mass_engine_out_kg": m, "std_kg": sd, "intercept_N": c, "n_windows": n}
                     for g, m, sd, c, n in self.gears],
        }

    @classmethod
    def from_dict(cls, data: dict, source: str = "engine inertia") -> EngineOutInertia:
        from logtools.errors import ConfigError

        try:
            gears = tuple((int(g["gear"]), float(g["equivalent_mass_engine_out_kg"]), float(g.get("std_kg", "nan")),
                           float(g.get("intercept_N", 0.0)), int(g.get("n_windows", 0))) for g in data["gear"])
            return cls(engine_inertia_kg_m2=float(data["engine_inertia_kg_m2"]), gears=gears)
        except (KeyError, TypeError, ValueError) as exc:
            raise ConfigError(f"{source}: not an engine-out inertia file ({exc})") from None

    @property
    def rotating_mass_kg(self) -> tuple[tuple[int, float], ...]:
        return tuple((gear, mass) for gear, mass, _, _, _ in self.gears)

    @property
    def intercept_N(self) -> tuple[tuple[int, float], ...]:
        return tuple((gear, intercept) for gear, _, _, intercept, _ in self.gears)


def fit_engine_out_inertia(
    logs: Sequence[tuple[str, pd.DataFrame, float]],
    sheet: VehicleDataSheet,
    friction: FrictionCalibration,
    torque_lag_s: float = 0.0,
    use_accelerometer: bool = False,
    engine_inertia_kg_m2: float | None = None,
    min_windows_for_intercept: int = 99,
    min_acceleration_spread_mps2: float = 0.2,
) -> EngineOutInertia:
    """Eq. 7 with eq. 1 explicit over constant-acceleration runs at known mass.

    Args:
        logs: (name, canonical signals, known total mass [kg]) of constant-acceleration runs.
        sheet: data sheet. friction: eq. 6 calibration (R_total; its torque gain is divided out).
        torque_lag_s: torque-signal delay [s].
        engine_inertia_kg_m2: J_E [kg m^2] for every run (None: each run its own fit, as the
            replay does for each drive; the median is kept as the fallback for drives too steady to
            fit it).
        use_accelerometer: the mass side with the accelerometer (grade included, its bias too) or,
            by default, with the wheel-speed acceleration (as calib does: a bias of 0.05 m/s^2 is
            90 N on a 1810 kg car, more than a gentle run's grade on a test track).
    """
    from calib.segments import find_constant_accelerations

    calibrated = sorted(entry.gear for entry in friction.gears)
    placeholder = InertiaCalibration(tuple(GearInertia(g, 0.0, 0.0) for g in calibrated), reference_mass_kg=0.0)
    windows = []
    own = [engine_inertia_fit(df, sheet, friction.engine_torque_gain)[0] for _, df, _ in logs]
    finite = [value for value in own if np.isfinite(value)]
    if engine_inertia_kg_m2 is None and not finite:
        raise EstimationError("no run lets the engine inertia be fitted (converter open, engine accelerating)")
    median = float(np.median(finite)) if finite else float(engine_inertia_kg_m2 or 0.0)
    for (name, df, mass_kg), run_inertia in zip(logs, own, strict=True):
        segments, _ = find_constant_accelerations(df, sheet, name)
        if not segments:
            continue
        # each run with its own J_E (as the replay does per drive), else the given / median value
        if engine_inertia_kg_m2 is not None:
            run_inertia = engine_inertia_kg_m2
        elif not np.isfinite(run_inertia):
            run_inertia = median
        options = ModelOptions(torque_lag_s=torque_lag_s, engine_inertia_kg_m2=run_inertia)
        regression = build_regression(df, sheet, friction, placeholder, options)
        # with m_eq = 0: force_N = F_w,out - C v^2 - F_fric; take the mass side at the known mass
        regressor = regression["regressor_mps2" if use_accelerometer else "wheel_regressor_mps2"].to_numpy()
        residual = regression["force_N"].to_numpy() - mass_kg * regressor
        acceleration = regression["wheel_acceleration_mps2"].to_numpy()
        time_s = df.index.to_numpy(dtype=float)
        for segment in segments:
            rows = (time_s >= segment.start_s) & (time_s <= segment.end_s) & np.isfinite(residual)
            if rows.sum() < 10:
                continue
            windows.append((segment.gear, float(np.mean(acceleration[rows])), float(np.mean(residual[rows])),
                            segment.duration_s))
    gears = []
    for gear in sorted({w[0] for w in windows}):
        data = np.array([w[1:] for w in windows if w[0] == gear])
        a, y, weight = data[:, 0], data[:, 1], data[:, 2] / data[:, 2].mean()
        with_intercept = len(a) >= min_windows_for_intercept and np.ptp(a) >= min_acceleration_spread_mps2
        design = np.stack([a, np.ones_like(a)], axis=1) if with_intercept else a[:, None]
        sw = np.sqrt(weight)
        coefficients, *_ = np.linalg.lstsq(design * sw[:, None], y * sw, rcond=None)
        dof = len(a) - design.shape[1]
        std = float("nan")
        if dof > 0:
            residual = y - design @ coefficients
            sigma2 = float(np.sum(weight * residual**2)) / dof
            std = float(np.sqrt(sigma2 * np.linalg.pinv((design * sw[:, None]).T @ (design * sw[:, None]))[0, 0]))
        gears.append((int(gear), float(coefficients[0]), std,
                      float(coefficients[1]) if with_intercept else 0.0, len(a)))
    if not gears:
        raise EstimationError("no constant-acceleration window in the runs")
    return EngineOutInertia(engine_inertia_kg_m2=median if engine_inertia_kg_m2 is None else engine_inertia_kg_m2,
                            gears=tuple(gears))
