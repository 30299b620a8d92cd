"""The Table 1 gate: each condition at its thresholds, shift settling, windows, validity, config."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from logtools.errors import ConfigError
from logtools.io import read_toml
from pipelines.estimation.gate import GateConfig, around_events, evaluate_gate, frozen_samples, windows_of

RATE_HZ = 100.0
G = 9.80665  # [m/s^2]
RPM = 2 * math.pi / 60  # [rad/s per rpm]


def passing_frame(n: int = 400) -> pd.DataFrame:
    """Signals that satisfy every condition (gear 2, SR 0.65, 2000 rpm, 0.2 g), with small ripple."""
    time_s = np.arange(n) / RATE_HZ
    ripple = 1e-3 * np.sin(np.arange(n))  # not frozen
    engine = 2000 * RPM + ripple
    return pd.DataFrame(
        {
            "engine_speed": engine,
            "engine_torque": 150 + ripple,
            "turbine_speed": 0.65 * engine,
            "gear": np.full(n, 2.0),
            "gear_shift_active": np.zeros(n),
            "longitudinal_acceleration": 0.2 * G + ripple,
            "vehicle_speed": 5 + ripple,
            "brake_switch": np.zeros(n),
            "brake_pressure": np.zeros(n),
        },
        index=pd.Index(time_s, name="time_s"),
    )


def test_defaults_are_table_1_and_the_shipped_toml() -> None:
    # Reference: Table 1 of the paper (gear 1-3, SR 0.5-0.8, > 1500 rpm, > 0.1 g).
    config = GateConfig()
    assert (config.gear_min, config.gear_max) == (1, 3)
    assert (config.speed_ratio_min, config.speed_ratio_max) == (0.5, 0.8)
    assert config.engine_speed_min_rpm == 1500.0
    assert config.longitudinal_acceleration_min_g == 0.1
    shipped = Path(__file__).resolve().parents[1] / "pipelines" / "gate_defaults.toml"
    assert GateConfig.from_dict(read_toml(shipped)) == config


def test_all_conditions_met_gives_one_window() -> None:
    result = evaluate_gate(passing_frame())
    assert result.passed.all()
    assert result.n_windows == 1
    assert result.gated_s == pytest.approx(4.0, abs=1e-9)  # 400 samples at 100 Hz


@pytest.mark.parametrize(
    ("column", "value", "passes"),
    [
        ("gear", 0.0, False), ("gear", 1.0, True), ("gear", 3.0, True), ("gear", 4.0, False),
        ("engine_speed_rpm", 1499.0, False), ("engine_speed_rpm", 1501.0, True),
        ("acceleration_g", 0.099, False), ("acceleration_g", 0.101, True),
        ("speed_ratio", 0.49, False), ("speed_ratio", 0.51, True), ("speed_ratio", 0.79, True),
        ("speed_ratio", 0.81, False),
        ("brake_switch", 1.0, False), ("brake_pressure", 5e5, False),
    ],
)
def test_each_condition_at_its_threshold(column: str, value: float, passes: bool) -> None:
    df = passing_frame()
    rows = slice(100, 300)  # 2 s in the middle
    if column == "engine_speed_rpm":
        df.iloc[rows, df.columns.get_loc("engine_speed")] = value * RPM + 1e-3 * np.sin(np.arange(200))
        df["turbine_speed"] = 0.65 * df["engine_speed"]
    elif column == "acceleration_g":
        df.iloc[rows, df.columns.get_loc("longitudinal_acceleration")] = value * G + 1e-3 * np.sin(np.arange(200))
    elif column == "speed_ratio":
        df.iloc[rows, df.columns.get_loc("turbine_speed")] = value * df["engine_speed"].iloc[rows]
    else:
        df.iloc[rows, df.columns.get_loc(column)] = value
    result = evaluate_gate(df, GateConfig(shift_settle_s=0.0, shift_lead_s=0.0))
    assert bool(result.passed[200]) is passes


def test_shift_settle_and_lead_exclude_exact_sample_counts() -> None:
    df = passing_frame(600)
    df.iloc[300:310, df.columns.get_loc("gear_shift_active")] = 1.0
    config = GateConfig(shift_settle_s=0.5, shift_lead_s=0.3, min_window_s=0.0)
    result = evaluate_gate(df, config)
    # 30 samples before the flag (0.3 s at 100 Hz), the 10 flagged, 50 after the last flagged one
    assert np.flatnonzero(~result.passed).tolist() == list(range(270, 360))


def test_gear_change_counts_as_a_shift() -> None:
    df = passing_frame(600)
    df.iloc[300:, df.columns.get_loc("gear")] = 3.0
    result = evaluate_gate(df, GateConfig(shift_settle_s=0.5, shift_lead_s=0.0, min_window_s=0.0))
    assert np.flatnonzero(~result.passed).tolist() == list(range(300, 351))


def test_short_windows_are_dropped() -> None:
    df = passing_frame(400)
    df.iloc[150:152, df.columns.get_loc("brake_switch")] = 1.0  # splits into 1.5 s and 2.48 s
    result = evaluate_gate(df, GateConfig(min_window_s=2.0))
    assert result.n_windows == 1
    assert result.windows[0][0] == pytest.approx(1.52)


def test_nan_and_frozen_signals_are_invalid() -> None:
    df = passing_frame(400)
    df.iloc[50:60, df.columns.get_loc("engine_torque")] = np.nan
    df.iloc[200:300, df.columns.get_loc("longitudinal_acceleration")] = 2.0  # held for 1 s
    result = evaluate_gate(df, GateConfig(stale_s=0.5, min_window_s=0.0))
    assert not result.passed[50:60].any()
    assert not result.passed[200:300].any()
    assert result.passed[100:200].all()


def test_helpers_on_hand_made_masks() -> None:
    assert windows_of(np.array([0, 1, 1, 0, 1], bool)) == [(1, 3), (4, 5)]
    events = np.zeros(10, bool)
    events[5] = True
    assert np.flatnonzero(around_events(events, 100.0, 0.02, 0.01)).tolist() == [4, 5, 6, 7]
    values = np.array([1, 1, 1, 1, 2, 3], float)
    assert frozen_samples(values, 100.0, 0.03).tolist() == [True] * 4 + [False] * 2


def test_config_errors_name_the_key() -> None:
    with pytest.raises(ConfigError, match="unknown gate key 'gear_maximum'"):
        GateConfig.from_dict({"gate": {"gear_maximum": 3}}, source="gate.toml")
    with pytest.raises(ConfigError, match="'engine_speed_min_rpm' is 'fast'"):
        GateConfig.from_dict({"gate": {"engine_speed_min_rpm": "fast"}})
    assert GateConfig.from_dict({"gate": {"gear_max": 2}}).gear_max == 2


def test_steady_torque_condition_cuts_a_pedal_transient() -> None:
    # Reference: a hand-made torque ramp of -80 N m/s for 1 s (samples 150-250) in a passing frame;
    # with a 30 N m/s limit the centred 0.25 s mean of its derivative exceeds the limit there (and
    # within the 12-sample half window around the ramp's ends), so the one window splits into the
    # stretches before and after; disabled (0, the default) the frame passes whole.
    frame = passing_frame()
    torque = frame["engine_torque"].to_numpy(dtype=float).copy()
    ramp = np.arange(400)
    torque = torque + np.clip(-0.8 * (ramp - 150), -80.0, 0.0)  # -0.8 N m per 10 ms sample
    frame["engine_torque"] = torque
    assert evaluate_gate(frame).n_windows == 1
    result = evaluate_gate(frame, GateConfig(engine_torque_rate_max_Nm_per_s=30.0))
    assert result.n_windows == 2
    assert not result.passed[160:240].any()
    assert result.passed[:130].all() and result.passed[270:].all()
