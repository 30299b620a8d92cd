"""DBC unit strings -> SI: an explicit table, never a guess.

A DBC states units as free text ("km/h", "Nm", "1/min", "°/s").  Each string the project
accepts is listed here with the SI unit of the glossary it converts to and
``si = value * factor + offset``.  A string not in the table is an error for a mapped signal
unless the signal map states the unit.  Deliberate choices:

- "Nm", "N.m", "N*m", "NM", "Unit_NewtoMeter" are newton-metres, never nanometres.  Lower-case
  "nm" is deliberately absent: it is ambiguous, so a signal map must state its unit.
- Vector's "Unit_..." spellings (VW MQB/MEB DBCs) are listed alongside the plain ones.
- "g" is the standard acceleration of gravity, 9.80665 m/s^2 (an acceleration signal in g),
  not grams.
- "%" converts to the dimensionless fraction (factor 0.01); pedal positions are 0..1 in the
  glossary.
- Pressures convert to pascal gauge as the DBC states them (no atmospheric offset is added).
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class UnitConversion:
    """``si_value = value * factor + offset``, in ``si_unit`` (glossary spelling)."""

    si_unit: str
    factor: float
    offset: float = 0.0

    def apply(self, value):
        return value * self.factor + self.offset if (self.factor != 1.0 or self.offset != 0.0) else value


_RPM = 2.0 * math.pi / 60.0  # [rad/s per rev/min]
_DEGREE = math.pi / 180.0  # [rad per degree]
_KPH = 1000.0 / 3600.0  # [m/s per km/h]
_MPH = 1609.344 / 3600.0  # [m/s per mile/h]; international mile = 1609.344 m
STANDARD_GRAVITY = 9.80665  # [m/s^2], CGPM 1901

UNITS: dict[str, UnitConversion] = {
    # angular speed
    "rad/s": UnitConversion("rad/s", 1.0),
    "rpm": UnitConversion("rad/s", _RPM),
    "RPM": UnitConversion("rad/s", _RPM),
    "Rpm": UnitConversion("rad/s", _RPM),
    "1/min": UnitConversion("rad/s", _RPM),
    "U/min": UnitConversion("rad/s", _RPM),
    "r/min": UnitConversion("rad/s", _RPM),
    "rev/min": UnitConversion("rad/s", _RPM),
    "deg/s": UnitConversion("rad/s", _DEGREE),
    "deg/sec": UnitConversion("rad/s", _DEGREE),
    "°/s": UnitConversion("rad/s", _DEGREE),
    "degree/s": UnitConversion("rad/s", _DEGREE),
    "Deg/s": UnitConversion("rad/s", _DEGREE),
    "Unit_MinutInver": UnitConversion("rad/s", _RPM),
    "Unit_DegreOfArcPerSecon": UnitConversion("rad/s", _DEGREE),
    # speed
    "m/s": UnitConversion("m/s", 1.0),
    "km/h": UnitConversion("m/s", _KPH),
    "kph": UnitConversion("m/s", _KPH),
    "KPH": UnitConversion("m/s", _KPH),
    "kmh": UnitConversion("m/s", _KPH),
    "km/hr": UnitConversion("m/s", _KPH),
    "Km/h": UnitConversion("m/s", _KPH),
    "KM/H": UnitConversion("m/s", _KPH),
    "mph": UnitConversion("m/s", _MPH),
    "MPH": UnitConversion("m/s", _MPH),
    "Unit_KiloMeterPerHour": UnitConversion("m/s", _KPH),
    "Unit_KilometerPerHour": UnitConversion("m/s", _KPH),
    "Unit_MeterPerSecond": UnitConversion("m/s", 1.0),
    # torque: newton-metres
    "N*m": UnitConversion("N*m", 1.0),
    "Nm": UnitConversion("N*m", 1.0),
    "NM": UnitConversion("N*m", 1.0),
    "N.m": UnitConversion("N*m", 1.0),
    "N m": UnitConversion("N*m", 1.0),
    "N·m": UnitConversion("N*m", 1.0),
    "Unit_NewtoMeter": UnitConversion("N*m", 1.0),
    "Unit_centiNewtoMeter": UnitConversion("N*m", 0.01),
    # force
    "N": UnitConversion("N", 1.0),
    # angle
    "rad": UnitConversion("rad", 1.0),
    "deg": UnitConversion("rad", _DEGREE),
    "Deg": UnitConversion("rad", _DEGREE),
    "degree": UnitConversion("rad", _DEGREE),
    "degrees": UnitConversion("rad", _DEGREE),
    "°": UnitConversion("rad", _DEGREE),
    "Unit_DegreOfArc": UnitConversion("rad", _DEGREE),
    # linear acceleration
    "m/s^2": UnitConversion("m/s^2", 1.0),
    "m/s2": UnitConversion("m/s^2", 1.0),
    "m/s²": UnitConversion("m/s^2", 1.0),
    "m/s/s": UnitConversion("m/s^2", 1.0),
    "m/sec2": UnitConversion("m/s^2", 1.0),
    "g": UnitConversion("m/s^2", STANDARD_GRAVITY),
    "G": UnitConversion("m/s^2", STANDARD_GRAVITY),
    "Unit_MeterPerSeconSquar": UnitConversion("m/s^2", 1.0),
    # fractions and flags
    "%": UnitConversion("1", 0.01),
    "1": UnitConversion("1", 1.0),
    "-": UnitConversion("1", 1.0),
    "Unit_PerCent": UnitConversion("1", 0.01),
    "Unit_Percent": UnitConversion("1", 0.01),
    "Unit_None": UnitConversion("1", 1.0),
    # pressure
    "Pa": UnitConversion("Pa", 1.0),
    "kPa": UnitConversion("Pa", 1e3),
    "MPa": UnitConversion("Pa", 1e6),
    "bar": UnitConversion("Pa", 1e5),
    "mbar": UnitConversion("Pa", 1e2),
    "hPa": UnitConversion("Pa", 1e2),
    "Unit_Bar": UnitConversion("Pa", 1e5),
    "psi": UnitConversion("Pa", 6894.757293168),  # [Pa per lbf/in^2], NIST SP 811
    # time
    "s": UnitConversion("s", 1.0),
    "ms": UnitConversion("s", 1e-3),
    "us": UnitConversion("s", 1e-6),
    "Unit_Secon": UnitConversion("s", 1.0),
    "Unit_MilliSecon": UnitConversion("s", 1e-3),
    # length
    "m": UnitConversion("m", 1.0),
    "mm": UnitConversion("m", 1e-3),
    "cm": UnitConversion("m", 1e-2),
    "km": UnitConversion("m", 1e3),
    "Unit_Meter": UnitConversion("m", 1.0),
    "Unit_Centimeter": UnitConversion("m", 1e-2),
    "Unit_MilliMeter": UnitConversion("m", 1e-3),
    "Unit_KiloMeter": UnitConversion("m", 1e3),
    # temperature
    "K": UnitConversion("K", 1.0),
    "degC": UnitConversion("K", 1.0, 273.15),
    "°C": UnitConversion("K", 1.0, 273.15),
    "Unit_DegreCelsi": UnitConversion("K", 1.0, 273.15),
}

# Canonical units that a unit-less DBC signal (unit "") converts to with factor 1: counts, enums, flags.
DIMENSIONLESS = ("1", "bool")


class UnknownUnitError(KeyError):
    """A unit string not in :data:`UNITS`."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


def unit_conversion(unit: str) -> UnitConversion:
    """The SI conversion of a DBC unit string (surrounding blanks ignored, case kept).

    Raises:
        UnknownUnitError: the string is not in the table.
    """
    key = unit.strip()
    if key in UNITS:
        return UNITS[key]
    raise UnknownUnitError(f"unknown unit {unit!r}; known units: {', '.join(sorted(UNITS))}")


def same_si_unit(a: str, b: str) -> bool:
    """Whether two SI unit spellings are the same unit ("bool" counts as dimensionless)."""

    def norm(unit: str) -> str:
        unit = unit.replace(" ", "").replace("·", "*").replace("²", "^2")
        return "1" if unit in ("bool", "", "-") else unit

    return norm(a) == norm(b)
