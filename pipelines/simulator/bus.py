"""From a simulated run to CAN messages, as the ECUs of ``data/vehicle.dbc`` would send them.

Each DBC message is sent at its ``GenMsgCycleTime`` with a seeded phase and a small jitter; each
signal carries the sensor-level value (``sensors.SensorModel``: noise, bias, gain error, transport
delay) converted to the DBC's unit; the encoder (``logtools.encode``) quantises to the DBC scale.
Frames are dropped at random (``drop_probability``, seeded) with their alive counters skipping, as a
real bus logger shows it.  Messages the pipeline must ignore (engine status pages, body, climate,
diagnostic responses) carry plausible slowly varying values.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np
import pandas as pd

from .sensors import SensorModel
from .simulation import SimulationResult
from .vehicle import RPM

DATA_DIR = Path(str(resources.files("pipelines.simulator") / "data"))
DBC_PATH = DATA_DIR / "vehicle.dbc"
SIGNAL_MAP_PATH = DATA_DIR / "signal_map.toml"

KMH_PER_MPS = 3.6
DEG_PER_RAD = 180.0 / np.pi
BAR_PER_PA = 1e-5

# DBC message -> DBC signal -> (canonical signal, factor SI -> DBC unit)
CANONICAL_SIGNALS: dict[str, dict[str, tuple[str, float]]] = {
    "EMS1": {"EngSpd": ("engine_speed", 1.0 / RPM), "EngTqAct": ("engine_torque", 1.0)},
    "PEDAL": {"AccPedPos": ("accelerator_pedal", 100.0)},
    "TCU1": {"GearAct": ("gear", 1.0), "ShiftActv": ("gear_shift_active", 1.0),
             "TccLocked": ("lockup_engaged", 1.0), "TurbSpd": ("turbine_speed", 1.0 / RPM)},
    "WHL_SPD": {"WhlSpdFL": ("wheel_speed_front_left", KMH_PER_MPS),
                "WhlSpdFR": ("wheel_speed_front_right", KMH_PER_MPS),
                "WhlSpdRL": ("wheel_speed_rear_left", KMH_PER_MPS),
                "WhlSpdRR": ("wheel_speed_rear_right", KMH_PER_MPS)},
    "ESP_SENS": {"YawRate": ("yaw_rate", DEG_PER_RAD), "LatAccel": ("lateral_acceleration", 1.0),
                 "LongAccel": ("longitudinal_acceleration", 1.0)},
    "ESP_VEH": {"VehSpd": ("vehicle_speed", KMH_PER_MPS)},
    "BRK": {"BrkPres": ("brake_pressure", BAR_PER_PA), "BrkSw": ("brake_switch", 1.0)},
    "SAS": {"SteerAngle": ("steering_wheel_angle", DEG_PER_RAD)},
}
ALIVE_COUNTERS = {"EMS1": ("EMS1_AliveCnt", 16), "PEDAL": ("PEDAL_AliveCnt", 16), "TCU1": ("TCU1_AliveCnt", 16),
                  "WHL_SPD": ("WHL_AliveCnt1", 4), "ESP_SENS": ("ESP_SENS_AliveCnt", 16),
                  "ESP_VEH": ("ESP_VEH_AliveCnt", 16), "BRK": ("BRK_AliveCnt", 16), "SAS": ("SAS_AliveCnt", 16)}
DIAGNOSTIC_PERIOD_S = 1.0  # a tester polls the EMS once a second


@dataclass(frozen=True)
class BusParameters:
    """Bus timing effects.

    Attributes:
        drop_probability: chance that any one frame is lost [1].
        jitter_s: standard deviation of the send-time jitter [s] (clipped to 3 sigma).
        include_ignorable: also send the body, climate, engine-status and diagnostic messages.
    """

    drop_probability: float = 0.002
    jitter_s: float = 5e-5
    include_ignorable: bool = True


def _send_times(cycle_s: float, end_s: float, rng: np.random.Generator, jitter_s: float) -> np.ndarray:
    """Send times [s] of a cyclic message: nominal grid from a seeded phase plus clipped jitter.

    The phase starts at 3 jitter sigmas so the first frame is never before t = 0 (a logger's time
    origin): with ``uniform(0, cycle)`` a first frame could land at -34 us (seed 2), which a BLF
    writer stores as an unsigned offset and a reader sees as a backward time stamp.
    """
    phase = rng.uniform(3 * jitter_s, cycle_s)  # the first frame never before t = 0
    nominal = np.arange(phase, end_s, cycle_s)
    jitter = np.clip(rng.normal(0.0, jitter_s, nominal.size), -3 * jitter_s, 3 * jitter_s)
    return np.round(nominal + jitter, 6)  # microsecond time stamps, as a logger writes them


def _extras(result: SimulationResult, model: SensorModel) -> dict[str, Callable[[np.ndarray], np.ndarray]]:
    """Signals that are not canonical: the TCU's target gear and clutch state, the driver's torque request."""
    states = result.states
    time = states["time_s"].to_numpy()

    def held(column: str, delay: float) -> Callable[[np.ndarray], np.ndarray]:
        values = states[column].to_numpy()

        def at(times: np.ndarray) -> np.ndarray:
            index = np.clip(np.searchsorted(time, times - delay, side="right") - 1, 0, time.size - 1)
            return values[index]

        return at

    tcu_delay = model.params.delay("gear")
    torque = model.true_continuous["engine_torque"]
    reduction = states["torque_reduction"].to_numpy()
    request = torque / np.maximum(1.0 - reduction, 0.2)
    torque_delay = model.params.delay("engine_torque")
    return {
        "GearTgt": held("engaged_gear", tcu_delay),
        "TccState": held("lockup_state", tcu_delay),
        "EngTqDriverReq": lambda times: np.interp(times - torque_delay, time, request),
        "EngFuelCutActv": lambda times: (np.interp(times, time, states["engine_torque_Nm"].to_numpy()) < -5.0)
        .astype(float),
    }


def build_messages(result: SimulationResult, dbc, rng: np.random.Generator,
                   bus: BusParameters | None = None) -> dict[str, pd.DataFrame]:
    """Per-message DataFrames (index: send time [s], columns: DBC signals in DBC units)."""
    bus = bus or BusParameters()
    model: SensorModel = result.sensor_model
    end = float(result.states["time_s"].iloc[-1])
    extras = _extras(result, model)
    messages: dict[str, pd.DataFrame] = {}
    by_name = {message.name: message for message in dbc.messages}
    for name, signals in CANONICAL_SIGNALS.items():
        message = by_name[name]
        times = _send_times(message.cycle_time / 1000.0, end, rng, bus.jitter_s)
        columns: dict[str, np.ndarray] = {}
        for signal, (canonical, factor) in signals.items():
            columns[signal] = model.values(canonical, times) * factor
        for signal in message.signal_tree:
            if isinstance(signal, str) and signal in extras:
                columns[signal] = extras[signal](times)
        if name == "EMS1":
            columns["EngIdleCtrlActv"] = (model.values("accelerator_pedal", times) < 0.01).astype(float)
            columns["EngFuelCutActv"] = extras["EngFuelCutActv"](times)
        if name == "TCU1":
            gear = columns["GearAct"]
            columns["GearLeverPos"] = np.where(gear == 0, 2.0, 3.0)
            columns["TransOilTemp"] = np.round(60.0 + 25.0 * (1.0 - np.exp(-times / 600.0)))
        if name == "WHL_SPD":
            counter = np.arange(times.size) % 4
            columns["WHL_AliveCnt2"] = counter.astype(float)
        counter_name, modulo = ALIVE_COUNTERS[name]
        columns[counter_name] = (np.arange(times.size) % modulo).astype(float)
        messages[name] = pd.DataFrame(columns, index=pd.Index(times, name="time"))
    if bus.include_ignorable:
        messages.update(_ignorable_messages(result, by_name, end, rng, bus))
    return {name: _drop_frames(table, rng, bus.drop_probability) for name, table in messages.items()}


def _ignorable_messages(result: SimulationResult, by_name, end: float, rng: np.random.Generator,
                        bus: BusParameters) -> dict[str, pd.DataFrame]:
    out: dict[str, pd.DataFrame] = {}
    distance = result.states["distance_m"].to_numpy()
    time = result.states["time_s"].to_numpy()
    odometer = rng.uniform(5000.0, 40000.0)
    times = _send_times(by_name["EMS2"].cycle_time / 1000.0, end, rng, bus.jitter_s)
    page = np.arange(times.size) % 3
    coolant = 88.0 + 2.0 * np.sin(times / 40.0)
    out["EMS2"] = pd.DataFrame({
        "EMS2_Mux": page.astype(float),
        "EngCoolantTemp": np.where(page == 0, coolant, np.nan), "IntakeAirTemp": np.where(page == 0, 31.5, np.nan),
        "BattVolt": np.where(page == 1, 14.1, np.nan), "FuelLevel": np.where(page == 1, 63.0, np.nan),
        "AmbientTemp": np.where(page == 2, 18.5, np.nan), "BaroPres": np.where(page == 2, 100.5, np.nan),
    }, index=pd.Index(times, name="time"))
    times = _send_times(by_name["BCM_STAT"].cycle_time / 1000.0, end, rng, bus.jitter_s)
    zeros = np.zeros(times.size)
    out["BCM_STAT"] = pd.DataFrame({
        "DoorOpenFL": zeros, "DoorOpenFR": zeros, "DoorOpenRL": zeros, "DoorOpenRR": zeros, "TailgateOpen": zeros,
        "HeadLampOn": zeros + 1.0, "WiperSpd": zeros, "TurnSigLeft": ((times % 60.0) < 3.0) * ((times % 0.8) < 0.4),
        "TurnSigRight": zeros, "Odometer": odometer + np.interp(times, time, distance) / 1000.0,
    }, index=pd.Index(times, name="time")).astype(float)
    times = _send_times(by_name["FATC1"].cycle_time / 1000.0, end, rng, bus.jitter_s)
    out["FATC1"] = pd.DataFrame({
        "CabinTemp": 21.0 + 1.5 * np.exp(-times / 120.0), "SetTempDriver": np.full(times.size, 21.5),
        "BlowerLevel": np.full(times.size, 3.0), "AcCompOn": np.ones(times.size), "AcCompTq": np.full(times.size, 6.0),
    }, index=pd.Index(times, name="time"))
    times = np.round(np.arange(rng.uniform(0.0, DIAGNOSTIC_PERIOD_S), end, DIAGNOSTIC_PERIOD_S), 6)
    # ISO-TP single frame "41 0C xx xx" (OBD mode 1 PID 0C, engine speed) packed into one 64-bit value
    rpm = np.clip(result.sensor_model.values("engine_speed", times) / RPM * 4.0, 0, 65535).astype(np.uint64)
    raw = (np.uint64(0x04) | (np.uint64(0x41) << np.uint64(8)) | (np.uint64(0x0C) << np.uint64(16))
           | ((rpm >> np.uint64(8)) << np.uint64(24)) | ((rpm & np.uint64(0xFF)) << np.uint64(32))
           | (np.uint64(0xAAAAAA) << np.uint64(40)))
    out["DIAG_RESP_EMS"] = pd.DataFrame({"DiagData": raw}, index=pd.Index(times, name="time"))
    return out


def _drop_frames(table: pd.DataFrame, rng: np.random.Generator, probability: float) -> pd.DataFrame:
    keep = rng.uniform(size=len(table)) >= probability
    return table[keep]
