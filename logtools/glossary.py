"""The canonical signal glossary: one name and one SI unit for every signal the project uses.

Every reader returns columns named from this glossary, in these units; every computation in
``calib`` and ``pipelines`` reads them by these names.  A user's DBC is bound to it by a signal
map (see ``logtools.signal_map``).

``kind`` decides how the resampler treats a signal: ``continuous`` signals are interpolated
linearly, ``discrete`` ones (gears, switches, enums) hold their last value.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

SignalKind = Literal["continuous", "discrete"]


@dataclass(frozen=True)
class CanonicalSignal:
    """One entry of the glossary.

    Attributes:
        name: canonical column name.
        unit: SI unit of the column ("1" for dimensionless, "bool" for 0/1 flags).
        kind: ``continuous`` (interpolated) or ``discrete`` (held).
        description: what the signal is, and the sign convention.
    """

    name: str
    unit: str
    kind: SignalKind
    description: str


_SIGNALS = (
    CanonicalSignal("engine_speed", "rad/s", "continuous", "crankshaft angular speed omega_E"),
    CanonicalSignal(
        "engine_torque",
        "N*m",
        "continuous",
        "net engine torque at the crankshaft as estimated by the engine ECU, before the engine's "
        "own inertia is accelerated (T_Ein of eq. 1 of the paper)",
    ),
    CanonicalSignal("turbine_speed", "rad/s", "continuous", "torque-converter turbine (transmission input) speed"),
    CanonicalSignal("gear", "1", "discrete", "engaged gear: 0 neutral/park, -1 reverse, 1..N forward"),
    CanonicalSignal("gear_shift_active", "bool", "discrete", "1 while the transmission reports a shift under way"),
    CanonicalSignal("lockup_engaged", "bool", "discrete", "1 when the torque-converter lock-up clutch is closed"),
    CanonicalSignal("wheel_speed_front_left", "m/s", "continuous", "wheel circumferential speed, front left"),
    CanonicalSignal("wheel_speed_front_right", "m/s", "continuous", "wheel circumferential speed, front right"),
    CanonicalSignal("wheel_speed_rear_left", "m/s", "continuous", "wheel circumferential speed, rear left"),
    CanonicalSignal("wheel_speed_rear_right", "m/s", "continuous", "wheel circumferential speed, rear right"),
    CanonicalSignal("vehicle_speed", "m/s", "continuous", "vehicle speed over ground as reported by the ESP"),
    CanonicalSignal(
        "longitudinal_acceleration",
        "m/s^2",
        "continuous",
        "accelerometer reading along the vehicle x axis, forward positive; reads a_x + g sin(grade)",
    ),
    CanonicalSignal("lateral_acceleration", "m/s^2", "continuous", "accelerometer reading along y, left positive"),
    CanonicalSignal("yaw_rate", "rad/s", "continuous", "yaw rate about z, counter-clockwise (left turn) positive"),
    CanonicalSignal("steering_wheel_angle", "rad", "continuous", "steering-wheel angle, left positive"),
    CanonicalSignal("brake_pressure", "Pa", "continuous", "master-cylinder brake pressure (gauge)"),
    CanonicalSignal("brake_switch", "bool", "discrete", "1 while the brake pedal is pressed"),
    CanonicalSignal("accelerator_pedal", "1", "continuous", "accelerator pedal position, 0 released to 1 floored"),
)

GLOSSARY: dict[str, CanonicalSignal] = {signal.name: signal for signal in _SIGNALS}

WHEEL_SPEED_SIGNALS = (
    "wheel_speed_front_left",
    "wheel_speed_front_right",
    "wheel_speed_rear_left",
    "wheel_speed_rear_right",
)


def signal_kind(name: str) -> SignalKind:
    """Return ``continuous`` or ``discrete`` for a canonical signal name (unknown names: continuous)."""
    entry = GLOSSARY.get(name)
    return entry.kind if entry is not None else "continuous"
