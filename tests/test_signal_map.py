"""Signal maps and the unit table: conversions against their definitions, every error path."""

from __future__ import annotations

import math

import pytest
from decode_support import opendbc_databases

from logtools.dbc import load_dbc_string
from logtools.errors import SignalMapError
from logtools.signal_map import load_signal_map, signal_map_from_dict
from logtools.units import UNITS, UnknownUnitError, unit_conversion

RAV4_MAP = """
[signals.wheel_speed_front_left]
message = "WHEEL_SPEEDS"
signal = "WHEEL_SPEED_FL"

[signals.steering_wheel_angle]
message = "STEER_ANGLE_SENSOR"
signals = ["STEER_ANGLE", "STEER_FRACTION"]
bus = 0

[signals.brake_switch]
message = "BRAKE_MODULE"
signal = "BRAKE_PRESSED"
"""

TORQUE_DBC = """VERSION ""

BU_: ECU

BO_ 256 EMS: 8 ECU
 SG_ TORQUE : 0|16@1- (0.1,0) [-3276.8|3276.7] "Nm" ECU
 SG_ SPEED : 16|16@1+ (0.25,0) [0|16383.75] "" ECU
 SG_ SPEED_RPM : 32|16@1+ (0.25,0) [0|16383.75] "1/min" ECU
 SG_ TQ_NM : 48|16@1+ (1,0) [0|65535] "nm" ECU
"""


@pytest.fixture(scope="module")
def toyota(reference_dir):
    return opendbc_databases()["toyota_new_mc_pt_generated.dbc"]


@pytest.fixture(scope="module")
def torque_dbc():
    return load_dbc_string(TORQUE_DBC, source="ems.dbc")


def test_unit_table_against_definitions():
    # References: SI brochure (rpm = 2 pi / 60 rad/s), NIST SP 811 (mph = 0.44704 m/s exactly,
    # psi = 6894.757 Pa), CGPM 1901 (g = 9.80665 m/s^2); tolerance 1e-12 relative.
    assert math.isclose(unit_conversion("rpm").factor, 2 * math.pi / 60, rel_tol=1e-12)
    assert math.isclose(unit_conversion("1/min").factor, 2 * math.pi / 60, rel_tol=1e-12)
    assert math.isclose(unit_conversion("km/h").factor, 1 / 3.6, rel_tol=1e-12)
    assert math.isclose(unit_conversion("kph").factor, 1 / 3.6, rel_tol=1e-12)
    assert math.isclose(unit_conversion("mph").factor, 0.44704, rel_tol=1e-12)
    assert math.isclose(unit_conversion("psi").factor, 6894.757, rel_tol=1e-6)
    assert math.isclose(unit_conversion("g").factor, 9.80665, rel_tol=1e-12)
    assert math.isclose(unit_conversion("°").factor, math.pi / 180, rel_tol=1e-12)
    assert unit_conversion("bar").factor == 1e5 and unit_conversion("kPa").factor == 1e3
    assert unit_conversion("%").factor == 0.01 and unit_conversion("%").si_unit == "1"
    assert unit_conversion(" m/s² ").si_unit == "m/s^2"


def test_newton_metres_are_never_nanometres():
    for spelling in ("Nm", "N.m", "N*m", "NM", "N m", "Unit_NewtoMeter"):
        assert unit_conversion(spelling).si_unit == "N*m" and unit_conversion(spelling).factor == 1.0
    # lower-case "nm" is ambiguous: not in the table, the signal map must state the unit
    assert "nm" not in UNITS
    with pytest.raises(UnknownUnitError, match=r"unknown unit 'nm'"):
        unit_conversion("nm")


def test_rav4_map_validates_with_conversions(tmp_path, toyota):
    path = tmp_path / "rav4.toml"
    path.write_text(RAV4_MAP)
    signal_map = load_signal_map(path)
    assert signal_map["steering_wheel_angle"].signals == ("STEER_ANGLE", "STEER_FRACTION")
    assert signal_map["steering_wheel_angle"].bus == 0
    conversions = signal_map.validate(toyota)
    # the DBC states km/h and deg; the glossary wants m/s and rad
    assert math.isclose(conversions["wheel_speed_front_left"].factor, 1 / 3.6, rel_tol=1e-12)
    assert math.isclose(conversions["steering_wheel_angle"].factor, math.pi / 180, rel_tol=1e-12)
    assert conversions["brake_switch"].factor == 1.0  # unit-less flag -> bool


def test_torque_unit_and_overrides(torque_dbc):
    conversions = signal_map_from_dict(
        {
            "signals": {
                "engine_torque": {"message": "EMS", "signal": "TORQUE"},
                "engine_speed": {"message": "EMS", "signal": "SPEED", "unit": "rpm", "factor": 2.0},
                "turbine_speed": {"message": "EMS", "signal": "SPEED_RPM"},
            }
        },
        source="m.toml",
    ).validate(torque_dbc)
    assert conversions["engine_torque"].factor == 1.0  # "Nm": newton-metres
    assert math.isclose(conversions["engine_speed"].factor, 2.0 * 2 * math.pi / 60, rel_tol=1e-12)
    assert math.isclose(conversions["turbine_speed"].factor, 2 * math.pi / 60, rel_tol=1e-12)


def test_unknown_or_absent_unit_is_an_error_unless_stated(torque_dbc):
    unitless = signal_map_from_dict({"signals": {"engine_speed": {"message": "EMS", "signal": "SPEED"}}}, "m.toml")
    with pytest.raises(SignalMapError, match=r"m.toml: \[signals.engine_speed\]: unknown unit '' of EMS.SPEED in ems.dbc"):
        unitless.validate(torque_dbc)
    ambiguous = signal_map_from_dict({"signals": {"engine_torque": {"message": "EMS", "signal": "TQ_NM"}}}, "m.toml")
    with pytest.raises(SignalMapError, match=r"unknown unit 'nm' of EMS.TQ_NM"):
        ambiguous.validate(torque_dbc)
    stated = signal_map_from_dict(
        {"signals": {"engine_torque": {"message": "EMS", "signal": "TQ_NM", "unit": "Nm"}}}, "m.toml"
    )
    assert stated.validate(torque_dbc)["engine_torque"].factor == 1.0
    wrong = signal_map_from_dict({"signals": {"vehicle_speed": {"message": "EMS", "signal": "TORQUE"}}}, "m.toml")
    with pytest.raises(SignalMapError, match=r"unit 'Nm' converts to N\*m, but vehicle_speed is in m/s"):
        wrong.validate(torque_dbc)


def test_missing_message_and_signal_name_close_matches(toyota):
    bad_message = signal_map_from_dict(
        {"signals": {"wheel_speed_front_left": {"message": "WHEEL_SPEED", "signal": "WHEEL_SPEED_FL"}}}, "car.toml"
    )
    with pytest.raises(
        SignalMapError,
        match=r"car.toml: \[signals.wheel_speed_front_left\]: message 'WHEEL_SPEED' is not in .*toyota_new_mc_pt_generated.dbc; close matches: WHEEL_SPEEDS",
    ):
        bad_message.validate(toyota)
    bad_signal = signal_map_from_dict(
        {"signals": {"wheel_speed_front_left": {"message": "WHEEL_SPEEDS", "signal": "WHEEL_SPEED_LF"}}}, "car.toml"
    )
    with pytest.raises(SignalMapError, match=r"has no signal 'WHEEL_SPEED_LF'; close matches: WHEEL_SPEED_\w+"):
        bad_signal.validate(toyota)


def test_malformed_maps(tmp_path):
    with pytest.raises(SignalMapError, match=r"'engine_sped' is not a canonical signal; close matches: engine_speed"):
        signal_map_from_dict({"signals": {"engine_sped": {"message": "M", "signal": "S"}}}, "m.toml")
    with pytest.raises(SignalMapError, match=r"exactly one of signal"):
        signal_map_from_dict({"signals": {"gear": {"message": "M", "signal": "S", "signals": ["S"]}}}, "m.toml")
    with pytest.raises(SignalMapError, match=r"unknown key\(s\) \['scale'\]"):
        signal_map_from_dict({"signals": {"gear": {"message": "M", "signal": "S", "scale": 2}}}, "m.toml")
    with pytest.raises(SignalMapError, match=r"factor must be a non-zero number"):
        signal_map_from_dict({"signals": {"gear": {"message": "M", "signal": "S", "factor": 0}}}, "m.toml")
    with pytest.raises(SignalMapError, match=r"expected message ="):
        signal_map_from_dict({"signals": {"gear": {"signal": "S"}}}, "m.toml")
    with pytest.raises(SignalMapError, match=r"expected \[signals.<canonical name>\] tables"):
        signal_map_from_dict({"signal": {}}, "m.toml")
    broken = tmp_path / "broken.toml"
    broken.write_text("[signals.gear\nmessage = 1\n")
    with pytest.raises(SignalMapError, match=r"broken.toml: invalid TOML"):
        load_signal_map(broken)
    with pytest.raises(FileNotFoundError):
        load_signal_map(tmp_path / "absent.toml")
