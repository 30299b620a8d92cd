"""The engine's own inertia J_E of eq. 1 of the paper, from the converter relation.

    T_Eout = T_Ein - J_E domega_E/dt                                                    (eq. 1)

With the lock-up clutch open, T_Eout drives the converter's pump, which absorbs
``T_pump = (omega_E / K(SR))^2`` (the capacity factor K of the data sheet), plus the oil pump
``T_0`` (roughly constant).  So, per sample of an open-converter stretch in gear,

    T_Ein / gain - (omega_E / K(SR))^2 = J_E domega_E/dt + T_0

is linear in J_E; the throttle steps of constant-acceleration runs and launches make the engine
speed flare (domega_E/dt up to ~200 rad/s^2), which is what makes J_E observable.

The torque signal arrives later than the engine speed (their transport delays differ by tens of
ms); during a flare 10 ms of delay moves J_E by about 5 %.  So the delay is fitted with J_E: the
lag ``engine_torque_lag_s`` that minimises the residual of the pooled least squares (one T_0 per
log), refined by a parabola through the minimum.

Both signals are low-passed by the same zero-phase filter before the derivative, which keeps the
relation exact for a constant J_E.  Everything here is a pure function on canonical DataFrames.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from calib.conditioning import LOCKED, OPEN, derivative, lockup_state, lowpass, time_shift
from calib.errors import CalibrationError
from calib.physics import converter_speed_ratio, pump_torque
from calib.vehicle import VehicleDataSheet

FILTER_CUTOFF_HZ = 2.0
"""Low-pass cutoff of the J_E fit [Hz]: keeps the flare (a ~0.1 s torque lag) and drops sensor noise."""
SPEED_RATIO_RANGE = (0.2, 0.85)
"""Converter speed ratios [1] whose samples enter the converter relation: below SR 0.85 the capacity
falls by less than 4 % per 0.01 of speed ratio on common converters (d ln K^-2 / d SR > -4), so a
speed-ratio error of 0.005 moves the pump torque by under 2 %."""
WIDE_SPEED_RATIO_RANGE = (0.2, 0.90)
"""The range used when no log has enough samples in ``SPEED_RATIO_RANGE``: a tight converter runs
ramps and cruises above SR 0.85 (there d ln K^-2 / d SR is about -9: a 0.005 error in speed ratio
is 4 % of pump torque, which the jackknife std over logs shows)."""


@dataclass(frozen=True)
class EngineInertiaSamples:
    """The samples of one log that enter the eq. 1 fit: x = domega_E/dt [rad/s^2], y = T_Ein/gain - T_pump [N*m]."""

    source: str
    engine_acceleration_rad_s2: np.ndarray
    excess_torque_Nm: np.ndarray
    pump_torque_Nm: np.ndarray = field(default_factory=lambda: np.array([]))


def engine_inertia_samples(frame: pd.DataFrame, sheet: VehicleDataSheet, torque_gain: float = 1.0,
                           torque_lag_s: float = 0.0, source: str = "log", cutoff_hz: float = FILTER_CUTOFF_HZ,
                           min_torque_Nm: float = 20.0, speed_ratio_range: tuple[float, float] = SPEED_RATIO_RANGE,
                           turbine_lag_s: float = 0.0) -> EngineInertiaSamples:
    """Samples of the converter relation (module docstring) of one log.

    Kept: converter open (``calib.conditioning.lockup_state``) for at least 1/``cutoff_hz`` around the
    sample, SR = omega_T / omega_E inside ``speed_ratio_range``
    (below coupling, where K(SR) is defined and not too steep), a forward gear, no shift under way,
    torque above ``min_torque_Nm`` [N*m] (the engine drives).  ``torque_lag_s`` [s]: the torque
    signal is read that much later (positive: it arrives after the engine speed); ``turbine_lag_s``
    [s]: the same for the turbine speed (:func:`estimate_turbine_lag`).
    """
    time = np.asarray(frame.index, dtype=float)
    if time.size < 16:
        return EngineInertiaSamples(source, np.array([]), np.array([]))
    rate = 1.0 / float(np.median(np.diff(time)))
    engine_speed = lowpass(frame["engine_speed"].to_numpy(dtype=float), rate, cutoff_hz)
    turbine_speed = lowpass(time_shift(frame["turbine_speed"].to_numpy(dtype=float), rate, turbine_lag_s), rate,
                            cutoff_hz)
    speed_ratio = converter_speed_ratio(turbine_speed, engine_speed)
    torque = lowpass(time_shift(frame["engine_torque"].to_numpy(dtype=float), rate, torque_lag_s), rate, cutoff_hz)
    torque = torque / torque_gain
    pump = pump_torque(engine_speed, speed_ratio, sheet)
    acceleration = derivative(engine_speed, time)
    low, high = speed_ratio_range
    ok = np.isfinite(speed_ratio) & (speed_ratio > low) & (speed_ratio < high) & (torque > min_torque_Nm)
    ok &= np.nan_to_num(frame["gear"].to_numpy(dtype=float)) >= 1
    if "gear_shift_active" in frame.columns:
        ok &= np.nan_to_num(frame["gear_shift_active"].to_numpy(dtype=float), nan=1.0) < 0.5
    # 1/cutoff inside the open stretches: the zero-phase filter spreads a locked or slipping clutch's
    # torque (not in the relation) that far into them (on exact simulated launches the transient gain
    # came out 10 % low without this margin, 0.6 % with it)
    ok &= _inside(lockup_state(frame) == OPEN, round(rate / cutoff_hz))
    ok &= np.isfinite(torque) & np.isfinite(acceleration)
    return EngineInertiaSamples(source, acceleration[ok], (torque - pump)[ok], pump[ok])


def _inside(mask: np.ndarray, margin_samples: int, at_the_ends: bool = False) -> np.ndarray:
    """``mask`` with ``margin_samples`` taken off each end of every True run (binary erosion); a run
    touching the start or end of the log keeps that end unless ``at_the_ends``."""
    from scipy.ndimage import binary_erosion

    if margin_samples <= 0 or not mask.any():
        return mask
    return binary_erosion(mask, np.ones(2 * margin_samples + 1, dtype=bool), border_value=0 if at_the_ends else 1)


def _jackknife_std(estimates: np.ndarray) -> float:
    """Jackknife standard error from the leave-one-out ``estimates`` (one per left-out log)."""
    n = len(estimates)
    return float(np.sqrt((n - 1) / n * np.sum((estimates - estimates.mean()) ** 2)))


def engine_inertia_fit(frame: pd.DataFrame, sheet: VehicleDataSheet, torque_gain: float = 1.0,
                       cutoff_hz: float = FILTER_CUTOFF_HZ, min_torque_N_m: float = 20.0,
                       torque_lag_s: float = 0.0) -> tuple[float, float, int]:
    """J_E of eq. 1 from one log at a given torque lag: ``T_Ein/gain - (omega_E/K)^2 = J_E domega_E/dt + T_0``.

    Returns (J_E [kg m^2], T_0 [N m], samples used); NaN when fewer than 50 samples or the engine
    acceleration spans less than 1 rad/s^2 (nothing to fit).
    """
    samples = engine_inertia_samples(frame, sheet, torque_gain, torque_lag_s, cutoff_hz=cutoff_hz,
                                     min_torque_Nm=min_torque_N_m)
    x, y = samples.engine_acceleration_rad_s2, samples.excess_torque_Nm
    if x.size < 50 or np.ptp(x) < 1.0:
        return float("nan"), float("nan"), int(x.size)
    (inertia, offset), *_ = np.linalg.lstsq(np.stack([x, np.ones_like(x)], axis=1), y, rcond=None)
    return float(inertia), float(offset), int(x.size)


@dataclass(frozen=True)
class EngineInertiaEstimate:
    """J_E of eq. 1 fitted over several logs.

    Attributes:
        engine_inertia_kg_m2: J_E [kg m^2]. std_kg_m2: its standard error [kg m^2] (jackknife over
            logs with three or more, else least squares).
        engine_torque_lag_s: delay of the torque signal behind the engine speed found with it [s].
        offsets_Nm: T_0 per log [N m] (oil pump, accessories). n_samples: samples used.
        sources: the logs that contributed. lags_s, residual_ss: the lag scan (for plots).
        speed_ratio_range: the converter speed ratios whose samples were used [1].
        turbine_lag_s: the turbine speed's delay behind the engine speed that was undone [s].
    """

    engine_inertia_kg_m2: float
    std_kg_m2: float
    engine_torque_lag_s: float
    offsets_Nm: tuple[float, ...]
    n_samples: int
    sources: tuple[str, ...]
    lags_s: np.ndarray
    residual_ss: np.ndarray
    speed_ratio_range: tuple[float, float] = SPEED_RATIO_RANGE
    turbine_lag_s: float = 0.0


def _pooled_fit(samples: Sequence[EngineInertiaSamples]) -> tuple[np.ndarray, float]:
    x = np.concatenate([s.engine_acceleration_rad_s2 for s in samples])
    y = np.concatenate([s.excess_torque_Nm for s in samples])
    design = np.zeros((x.size, 1 + len(samples)))
    design[:, 0] = x
    row = 0
    for k, s in enumerate(samples):  # one T_0 per log: the oil pump's drag differs with temperature
        design[row: row + s.excess_torque_Nm.size, 1 + k] = 1.0
        row += s.excess_torque_Nm.size
    coefficients, *_ = np.linalg.lstsq(design, y, rcond=None)
    residual = y - design @ coefficients
    return coefficients, float(residual @ residual)


def fit_engine_inertia(logs: Sequence[tuple[str, pd.DataFrame]], sheet: VehicleDataSheet, torque_gain: float = 1.0,
                       max_lag_s: float = 0.08, lag_step_s: float = 0.005, min_samples: int = 50,
                       min_acceleration_span_rad_s2: float = 20.0,
                       speed_ratio_range: tuple[float, float] | None = None,
                       turbine_lag_s: float = 0.0, lag_centre_s: float = 0.0) -> EngineInertiaEstimate:
    """J_E (eq. 1) and the torque signal's lag behind the engine speed, pooled over ``logs``.

    Logs whose open-converter samples span less than ``min_acceleration_span_rad_s2`` [rad/s^2] of
    engine acceleration are left out (a steady drive cannot separate J_E from T_0).  The lag is
    scanned over ``lag_centre_s`` +-``max_lag_s`` [s] in ``lag_step_s`` steps and refined by a
    parabola through the smallest residual sum of squares.  ``speed_ratio_range``: the converter speed ratios used [1];
    None: ``SPEED_RATIO_RANGE``, or ``WIDE_SPEED_RATIO_RANGE`` when no log has enough samples in it.
    ``turbine_lag_s`` [s]: the turbine speed's delay behind the engine speed, undone before the speed
    ratio is formed (:func:`estimate_turbine_lag`; 10 ms moves J_E by 2-10 %: the pump torque follows
    the speed ratio steeply near coupling).

    Raises:
        CalibrationError: no log with an engine-speed flare in an open converter.
    """
    usable: list[tuple[str, pd.DataFrame]] = []
    used_range = SPEED_RATIO_RANGE
    for used_range in _candidate_ranges(speed_ratio_range):
        for source, frame in logs:
            x = engine_inertia_samples(frame, sheet, torque_gain, 0.0, source, speed_ratio_range=used_range,
                                       turbine_lag_s=turbine_lag_s).engine_acceleration_rad_s2
            if x.size >= min_samples and np.ptp(x) >= min_acceleration_span_rad_s2:
                usable.append((source, frame))
        if usable:
            break
    speed_ratio_range = used_range
    if not usable:
        raise CalibrationError(f"no log of {len(logs)} lets the engine inertia J_E be fitted (eq. 1): need a throttle "
                               "step with the converter open (a constant-acceleration run or a launch) at speed "
                               f"ratio {speed_ratio_range[0]:g}-{speed_ratio_range[1]:g}")
    lags = lag_centre_s + np.arange(-max_lag_s, max_lag_s + 1e-9, lag_step_s)

    def at(lag_s: float) -> tuple[list[EngineInertiaSamples], np.ndarray, float]:
        samples = [engine_inertia_samples(frame, sheet, torque_gain, lag_s, source, speed_ratio_range=speed_ratio_range,
                                          turbine_lag_s=turbine_lag_s) for source, frame in usable]
        coefficients, ss = _pooled_fit(samples)
        return samples, coefficients, ss

    scan = np.array([at(float(lag))[2] for lag in lags])
    best = int(np.argmin(scan))
    lag = float(lags[best])
    if 0 < best < lags.size - 1:
        left, centre, right = scan[best - 1: best + 2]
        curvature = left - 2.0 * centre + right
        if curvature > 0:
            lag += 0.5 * lag_step_s * (left - right) / curvature
    samples, coefficients, ss = at(lag)
    n = sum(s.excess_torque_Nm.size for s in samples)
    if len(samples) >= 3:
        jack = np.array([_pooled_fit([s for j, s in enumerate(samples) if j != k])[0][0] for k in range(len(samples))])
        std = _jackknife_std(jack)
    else:
        x = np.concatenate([s.engine_acceleration_rad_s2 for s in samples])
        dof = max(n - 1 - len(samples), 1)
        # samples 10 ms apart are correlated over the filter's ~0.25 s: count a quarter second as one
        std = float(np.sqrt(ss / dof / np.sum((x - x.mean()) ** 2) * 25.0))
    return EngineInertiaEstimate(float(coefficients[0]), std, lag, tuple(map(float, coefficients[1:])), n,
                                 tuple(source for source, _ in usable), lags, scan, speed_ratio_range,
                                 turbine_lag_s)


TURBINE_LAG_MIN_LOGS = 3
"""Logs with locked-converter engine-speed changes that a measured turbine-speed lag needs [1]."""
TURBINE_LAG_MAX_STD_S = 0.004
"""Largest jackknife std [s] at which the turbine-speed lag counts as measured (4 ms: J_E within 1-4 %)."""
TURBINE_LAG_STD_FLOOR_S = 0.001
"""Least std [s] a measured turbine-speed lag states: the jackknife over logs misses a bias they
share; on the simulated family the estimate came within 0.5 ms of the true transport delays."""
UNMEASURED_TURBINE_LAG_STD_S = 0.010
"""Std [s] of the turbine speed's delay behind the engine speed when no log measures it.  The two
come from different control units (transmission and engine), each 10-30 ms late on a production
bus, so their difference is of the order of +-10 ms; the lag is then taken as 0 and this std goes
into J_E's (:func:`calib.engine.fit_engine_inertia` refitted 1 std away)."""


@dataclass(frozen=True)
class TurbineLag:
    """The turbine-speed signal's delay behind the engine-speed signal.

    Attributes:
        lag_s: the delay [s] (positive: the turbine speed arrives later); 0 when not measured.
        std_s: its standard error [s] (jackknife over logs), or ``UNMEASURED_TURBINE_LAG_STD_S``.
        measured: whether the logs measured it. n_logs, n_samples: what they gave.
    """

    lag_s: float
    std_s: float
    measured: bool
    n_logs: int
    n_samples: int


def estimate_turbine_lag(logs: Sequence[tuple[str, pd.DataFrame]], cutoff_hz: float = FILTER_CUTOFF_HZ,
                         margin_s: float = 0.5, min_span_rad_s2: float = 20.0,
                         min_logs: int = TURBINE_LAG_MIN_LOGS, max_std_s: float = TURBINE_LAG_MAX_STD_S) -> TurbineLag:
    """The turbine speed's transport delay behind the engine speed, from locked-converter stretches.

    With the lock-up clutch closed omega_T = omega_E, so while the engine speed changes the logged
    difference is the difference of the two delays: ``omega_T(t) - omega_E(t) = -lag domega_E/dt``
    [rad/s].  Fitted by least squares with one offset per log over the samples at least ``margin_s``
    [s] inside a locked stretch without a shift, both speeds low-passed as in the J_E fit
    (``cutoff_hz`` [Hz]: unfiltered, the derivative's noise shrinks the slope towards 0).  The margin
    keeps out the state signal's own delay, the clutch's engagement and what the zero-phase filter
    spreads from the slipping converter outside into the stretch (0.2 s gave the lag 2-3 ms short).
    Only logs whose locked engine acceleration spans ``min_span_rad_s2`` [rad/s^2] count (launches and urban drives do; steady cruises and
    open-converter ramps do not).  Measured with ``min_logs`` such logs and a jackknife std within
    ``max_std_s`` [s] (stated as at least ``TURBINE_LAG_STD_FLOOR_S``); otherwise lag 0 with
    ``UNMEASURED_TURBINE_LAG_STD_S``.
    """
    pieces: list[tuple[np.ndarray, np.ndarray]] = []
    for _source, frame in logs:
        if "turbine_speed" not in frame.columns or "engine_speed" not in frame.columns or len(frame) < 64:
            continue
        time = np.asarray(frame.index, dtype=float)
        rate = 1.0 / float(np.median(np.diff(time)))
        engine_speed = lowpass(frame["engine_speed"].to_numpy(dtype=float), rate, cutoff_hz)
        turbine_speed = lowpass(frame["turbine_speed"].to_numpy(dtype=float), rate, cutoff_hz)
        inside = lockup_state(frame) == LOCKED
        if "gear_shift_active" in frame.columns:
            inside &= np.nan_to_num(frame["gear_shift_active"].to_numpy(dtype=float), nan=1.0) < 0.5
        inside = _inside(inside, max(round(margin_s * rate), 1), at_the_ends=True)
        acceleration = derivative(engine_speed, time)
        difference = turbine_speed - engine_speed
        inside &= np.isfinite(acceleration) & np.isfinite(difference)
        if inside.sum() >= 50 and np.ptp(acceleration[inside]) >= min_span_rad_s2:
            pieces.append((acceleration[inside], difference[inside]))

    def fit(chosen: Sequence[tuple[np.ndarray, np.ndarray]]) -> float:
        x = np.concatenate([a for a, _ in chosen])
        y = np.concatenate([d for _, d in chosen])
        design = np.zeros((x.size, 1 + len(chosen)))
        design[:, 0] = x
        row = 0
        for k, (a, _) in enumerate(chosen):
            design[row:row + a.size, 1 + k] = 1.0
            row += a.size
        coefficients, *_ = np.linalg.lstsq(design, y, rcond=None)
        return float(-coefficients[0])

    n_samples = sum(a.size for a, _ in pieces)
    if len(pieces) < min_logs:
        return TurbineLag(0.0, UNMEASURED_TURBINE_LAG_STD_S, False, len(pieces), n_samples)
    lag = fit(pieces)
    jack = np.array([fit([p for j, p in enumerate(pieces) if j != k]) for k in range(len(pieces))])
    std = _jackknife_std(jack)
    if std > max_std_s:
        return TurbineLag(0.0, UNMEASURED_TURBINE_LAG_STD_S, False, len(pieces), n_samples)
    return TurbineLag(lag, max(std, TURBINE_LAG_STD_FLOOR_S), True, len(pieces), n_samples)


def _candidate_ranges(speed_ratio_range: tuple[float, float] | None) -> tuple[tuple[float, float], ...]:
    """The speed-ratio ranges to try in turn: the one given, else the usual and then the wide one."""
    return (speed_ratio_range,) if speed_ratio_range is not None else (SPEED_RATIO_RANGE, WIDE_SPEED_RATIO_RANGE)


@dataclass(frozen=True)
class TransientTorqueGain:
    """The torque signal's gain from open-converter transients (launches, constant-acceleration runs).

    Attributes:
        gain: g in T_logged = g (T_pump + J_E domega_E/dt + T_0) [1]. std: its standard error [1]
            (jackknife over logs). n_samples: samples used. n_logs: logs that contributed.
        speed_ratio_range: the converter speed ratios whose samples were used [1].
    """

    gain: float
    std: float
    n_samples: int
    n_logs: int
    speed_ratio_range: tuple[float, float] = SPEED_RATIO_RANGE


TRANSIENT_GAIN_MIN_LOGS = 4
"""Logs with open-converter samples a transient torque gain needs [1] (:func:`fit_transient_torque_gain`)."""
TRANSIENT_GAIN_MIN_TOTAL_S = 5.0
"""Their open-converter samples' total duration it needs [s]."""


def fit_transient_torque_gain(logs: Sequence[tuple[str, pd.DataFrame]], sheet: VehicleDataSheet,
                              max_lag_s: float = 0.08, lag_step_s: float = 0.005, min_samples: int = 50,
                              speed_ratio_range: tuple[float, float] | None = None,
                              min_logs: int = TRANSIENT_GAIN_MIN_LOGS,
                              min_total_s: float = TRANSIENT_GAIN_MIN_TOTAL_S) -> TransientTorqueGain | None:
    """Gain of the logged engine torque from the converter relation through throttle transients.

    Eq. 1 with the pump's absorption: ``T_logged(t - lag) = g ((omega_E / K(SR))^2 + J_E domega_E/dt + T_0)``,
    linear in (g, g J_E, g T_0 per log) over the open-converter samples of :func:`engine_inertia_samples`
    (``speed_ratio_range``; None: SR 0.2-0.85, where the data sheet's K is well defined, or 0.2-0.90 when
    too few logs have samples there): the same K-factor reference as the steady
    open-converter cruises of ``calib.friction.estimate_torque_gain``, for a test plan without them.
    Through a transient the torque signal's delay behind the engine speed moves g (10 ms: about 1.5 %),
    so the delay is scanned over 0..``max_lag_s`` [s] and the one with the smallest residual kept.
    None when fewer than ``min_logs`` logs have ``min_samples`` samples or they hold less than
    ``min_total_s`` [s] together: the jackknife over logs cannot see a bias common to them, and two
    twin runs of one ramp (0.5 s each) gave 0.890 +- 0.003 for a true 1.03 on a tight converter.
    """
    def fit(chosen: Sequence[EngineInertiaSamples]) -> tuple[float, float]:
        n = sum(s.excess_torque_Nm.size for s in chosen)
        design = np.zeros((n, 2 + len(chosen)))
        target = np.zeros(n)
        row = 0
        for k, s in enumerate(chosen):
            size = s.excess_torque_Nm.size
            design[row:row + size, 0] = s.pump_torque_Nm
            design[row:row + size, 1] = s.engine_acceleration_rad_s2
            design[row:row + size, 2 + k] = 1.0
            target[row:row + size] = s.excess_torque_Nm + s.pump_torque_Nm  # T_logged
            row += size
        coefficients, *_ = np.linalg.lstsq(design, target, rcond=None)
        residual = target - design @ coefficients
        return float(coefficients[0]), float(residual @ residual)

    def in_range(speed_ratio_range: tuple[float, float]) -> TransientTorqueGain | None:
        counts = [(source, frame, engine_inertia_samples(frame, sheet, 1.0, 0.0, source,
                                                         speed_ratio_range=speed_ratio_range).excess_torque_Nm.size)
                  for source, frame in logs]
        usable = [(source, frame) for source, frame, count in counts if count >= min_samples]
        seconds = sum(count * float(np.median(np.diff(np.asarray(frame.index, dtype=float))))
                      for _, frame, count in counts if count >= min_samples)
        if len(usable) < min_logs or seconds < min_total_s:
            return None
        best: tuple[float, float, list[EngineInertiaSamples]] | None = None
        for lag in np.arange(0.0, max_lag_s + 1e-9, lag_step_s):
            samples = [engine_inertia_samples(frame, sheet, 1.0, float(lag), source, speed_ratio_range=speed_ratio_range)
                       for source, frame in usable]
            samples = [s for s in samples if s.excess_torque_Nm.size >= min_samples]
            if len(samples) < min_logs:
                continue
            gain, ss = fit(samples)
            ss /= sum(s.excess_torque_Nm.size for s in samples)
            if best is None or ss < best[1]:
                best = (gain, ss, samples)
        if best is None:
            return None
        gain, _, samples = best
        jack = np.array([fit([s for j, s in enumerate(samples) if j != k])[0] for k in range(len(samples))])
        std = _jackknife_std(jack)
        return TransientTorqueGain(gain, std, sum(s.excess_torque_Nm.size for s in samples), len(samples),
                                   speed_ratio_range)

    for candidate in _candidate_ranges(speed_ratio_range):
        estimate = in_range(candidate)
        if estimate is not None:
            return estimate
    return None
