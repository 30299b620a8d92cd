"""Mass estimation: the Table 1 gate, the eq. 5 regression and three estimators on one contract.

- ``gate``: ``GateConfig`` (Table 1 thresholds and the additions a real car needs), ``evaluate_gate``;
- ``model``: eq. 1-5 as pure functions, ``build_regression`` (``force_N = m * regressor_mps2``);
- ``paper.PaperEstimator``: per-window least squares, windows combined by information;
- ``rls.RLSEstimator``: recursive least squares with forgetting, mass and grade (Vahidi et al. 2005);
- ``kalman.KalmanEstimator``: filterpy Kalman filter + RTS smoother with the estimate's std.
"""

from __future__ import annotations

from pipelines.estimation.base import EstimationError, MassEstimator
from pipelines.estimation.gate import GateConfig, GateResult, evaluate_gate
from pipelines.estimation.kalman import KalmanEstimator
from pipelines.estimation.model import ModelOptions, build_regression
from pipelines.estimation.paper import PaperEstimator
from pipelines.estimation.rls import RLSEstimator

__all__ = [
    "EstimationError",
    "GateConfig",
    "GateResult",
    "KalmanEstimator",
    "MassEstimator",
    "ModelOptions",
    "PaperEstimator",
    "RLSEstimator",
    "build_regression",
    "evaluate_gate",
]
