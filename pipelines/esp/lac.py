"""Load-adaptive control (LAC, paper sec. 4 and Fig. 4).

The ESP's reference model starts at the data sheet's nominal mass.  When the estimated mass
differs from the reference model's mass by more than a threshold, LAC switches the reference
model to the estimated mass: its characteristic speed and the PID gains come from the gain table.
Without LAC the nominal entry is used whatever the load.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pipelines.esp.controller import PidGains, ReferenceModel
from pipelines.esp.table import GainTable


@dataclass(frozen=True)
class ControllerSetting:
    """What the ESP runs with.

    Attributes:
        reference_mass_kg: mass of the reference model [kg]. characteristic_speed_mps: v_ch [m/s].
        gains: PID gains. switched: whether LAC moved away from the nominal entry. reason: why.
        reference: the 2-DOF reference model at reference_mass_kg (None: steady-state reference only).
    """

    reference_mass_kg: float
    characteristic_speed_mps: float
    gains: PidGains
    switched: bool
    reason: str
    reference: ReferenceModel | None = None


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

    def _at(self, mass_kg: float, switched: bool, reason: str) -> ControllerSetting:
        return ControllerSetting(mass_kg, self.table.characteristic_speed(mass_kg), self.table.gains(mass_kg),
                                 switched, reason, self.table.reference_model(mass_kg))

    def nominal(self) -> ControllerSetting:
        return self._at(self.nominal_mass_kg, False, "nominal reference model")

    def select(self, estimated_mass_kg: float | None, enabled: bool = True,
               reference_mass_kg: float | None = None) -> ControllerSetting:
        """The setting for an estimated mass [kg] (None or NaN: no estimate, keep the reference)."""
        current = self.nominal_mass_kg if reference_mass_kg is None else reference_mass_kg
        if not enabled:
            return self._at(current, False, "LAC off: nominal reference model")
        if estimated_mass_kg is None or not math.isfinite(estimated_mass_kg):
            return self._at(current, False, "no mass estimate: reference model kept")
        difference = estimated_mass_kg - current
        if abs(difference) <= self.threshold_kg:
            return self._at(current, False, f"estimate within {self.threshold_kg:.0f} kg of the reference: kept")
        lo = self.table.entries[0].mass_kg
        hi = self.table.entries[-1].mass_kg
        note = "" if lo <= estimated_mass_kg <= hi else f" (outside the table {lo:.0f}-{hi:.0f} kg: held at its end)"
        return self._at(estimated_mass_kg, True,
                        f"switched to {estimated_mass_kg:.0f} kg (difference {difference:+.0f} kg){note}")
