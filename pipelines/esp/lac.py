"""Load-adaptive control (LAC, paper sec. 4 and Fig. 4).

The ESP's reference model starts at the data sheet's nominal mass.  When the estimated mass
differs from the reference model's mass by more than a threshold, LAC switches the reference
model to the estimated mass: its characteristic speed and the PID gains come from the gain table.
Without LAC the nominal entry is used whatever the load.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pipelines.esp.controller import PidGains
from pipelines.esp.table import GainTable


@dataclass(frozen=True)
class ControllerSetting:
    """What the ESP runs with.

    Attributes:
        reference_mass_kg: mass of the reference model [kg]. characteristic_speed_mps: v_ch [m/s].
        gains: PID gains. switched: whether LAC moved away from the nominal entry. reason: why.
    """

    reference_mass_kg: float
    characteristic_speed_mps: float
    gains: PidGains
    switched: bool
    reason: str


@dataclass(frozen=True)
class LoadAdaptiveControl:
    """LAC over a gain table.

    Attributes:
        table: the offline gain table. nominal_mass_kg: the data sheet's mass [kg].
        threshold_kg: |m_est - m_ref| above which the model is switched [kg]; 100 kg is about 5 %
            of the nominal mass, above the error of the estimate's average in the paper's Table 2 (< 1.5 %).
    """

    table: GainTable
    nominal_mass_kg: float
    threshold_kg: float = 100.0

    def nominal(self) -> ControllerSetting:
        m = self.nominal_mass_kg
        return ControllerSetting(m, self.table.characteristic_speed(m), self.table.gains(m), False,
                                 "nominal reference model")

    def select(self, estimated_mass_kg: float | None, enabled: bool = True,
               reference_mass_kg: float | None = None) -> ControllerSetting:
        """The setting for an estimated mass [kg] (None or NaN: no estimate, keep the reference)."""
        current = self.nominal() if reference_mass_kg is None else ControllerSetting(
            reference_mass_kg, self.table.characteristic_speed(reference_mass_kg),
            self.table.gains(reference_mass_kg), False, "current reference model")
        if not enabled:
            return ControllerSetting(current.reference_mass_kg, current.characteristic_speed_mps, current.gains,
                                     False, "LAC off: nominal reference model")
        if estimated_mass_kg is None or not math.isfinite(estimated_mass_kg):
            return ControllerSetting(current.reference_mass_kg, current.characteristic_speed_mps, current.gains,
                                     False, "no mass estimate: reference model kept")
        difference = estimated_mass_kg - current.reference_mass_kg
        if abs(difference) <= self.threshold_kg:
            return ControllerSetting(current.reference_mass_kg, current.characteristic_speed_mps, current.gains,
                                     False, f"estimate within {self.threshold_kg:.0f} kg of the reference: kept")
        lo = self.table.entries[0].mass_kg
        hi = self.table.entries[-1].mass_kg
        note = "" if lo <= estimated_mass_kg <= hi else f" (outside the table {lo:.0f}-{hi:.0f} kg: held at its end)"
        return ControllerSetting(estimated_mass_kg, self.table.characteristic_speed(estimated_mass_kg),
                                 self.table.gains(estimated_mass_kg), True,
                                 f"switched to {estimated_mass_kg:.0f} kg (difference {difference:+.0f} kg){note}")
