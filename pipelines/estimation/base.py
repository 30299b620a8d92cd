"""The small contract every mass estimator follows (scikit-learn's estimator convention).

The constructor only stores settings; ``fit(regression)`` takes the eq. 5 regression of one log
(``pipelines.estimation.model.build_regression``) with the gate's ``gated`` and ``window`` columns,
starts afresh, and returns ``self``.  Learned values end in ``_``:

- ``mass_kg_``: the log's estimate [kg]; ``mass_std_kg_``: its standard deviation [kg];
- ``trace_``: the running (causal) estimate per sample [kg] (NaN before the first gated sample),
  a ``pandas.Series`` on the regression's index;
- ``n_samples_``: gated samples used.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import pandas as pd

from logtools.errors import LogtoolsError


class EstimationError(LogtoolsError, ValueError):
    """A log cannot give a mass estimate (no gated samples, degenerate regressor)."""


REGRESSION_COLUMNS = ("force_N", "regressor_mps2", "gated")


class MassEstimator:
    """Base class: settings in the constructor, data in ``fit``."""

    name: ClassVar[str] = "base"

    mass_kg_: float
    mass_std_kg_: float
    trace_: pd.Series
    n_samples_: int

    def fit(self, regression: pd.DataFrame) -> MassEstimator:  # pragma: no cover - interface
        raise NotImplementedError

    def get_params(self) -> dict[str, Any]:
        """Settings given to the constructor."""
        return {key: value for key, value in vars(self).items() if not key.endswith("_")}

    def __repr__(self) -> str:
        params = ", ".join(f"{key}={value!r}" for key, value in self.get_params().items())
        return f"{type(self).__name__}({params})"


def gated_arrays(regression: pd.DataFrame, regressor: str = "regressor_mps2") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(mask, y, x): gated samples with finite terms; raises EstimationError if there are none."""
    missing = [c for c in ("force_N", regressor, "gated") if c not in regression.columns]
    if missing:
        raise EstimationError(f"regression lacks columns {missing}")
    y = regression["force_N"].to_numpy(dtype=float)
    x = regression[regressor].to_numpy(dtype=float)
    mask = regression["gated"].to_numpy(dtype=bool) & np.isfinite(y) & np.isfinite(x)
    if not mask.any():
        raise EstimationError("no gated samples: the drive never met the gate's operating conditions")
    return mask, y, x
