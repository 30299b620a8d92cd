"""The simulated test vehicle: hidden true parameters, scripted manoeuvres, a 1 kHz numba plant,
sensor effects, CAN logs and the campaign generator of ``data_samples/``.

In-memory API::

    from pipelines.simulator import TrueVehicle, default_vehicle, manoeuvres, simulate
    result = simulate(default_vehicle(), manoeuvres.launch(throttle=0.32), extra_load_kg=300, seed=1)
    result.sensors   # canonical glossary DataFrame at 100 Hz, SI, after sensor effects
    result.states    # true internal states (plant.CHANNELS) at 1 kHz
    result.truth     # the truth sidecar dict (COMMON.md schema)
"""

from __future__ import annotations

from . import manoeuvres
from .simulation import SimulationResult, loaded_vehicle, run_plant, simulate
from .vehicle import TrueVehicle, default_vehicle

__all__ = ["SimulationResult", "TrueVehicle", "default_vehicle", "loaded_vehicle", "manoeuvres", "run_plant",
           "simulate"]
