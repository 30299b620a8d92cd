"""The closed-loop driver adapted to the car it drives (issue 12, item C and its ISO 3888-1 follow-up).

:data:`pipelines.esp.manoeuvres.DEFAULT_DRIVER` is tuned once, on the unloaded car without ESP, and then
fixed: with 500 kg in the luggage compartment it still steers for the unloaded car.  A test driver
learns the car in the run-up laps; :func:`adapted_driver` is that driver: the same preview, lag,
rate limit and feedback gains, with the two quantities of its feed-forward that describe the car
replaced by the difference between the car it drives and the car it was tuned on:

- the feed-forward's understeer gradient (``delta = (L + K_us v^2) kappa``, Gillespie 1992 ch. 6) by the
  difference of the cars' steady-state gradients ``K_us = L / v_ch^2``, ``v_ch`` measured the way the gain
  table measures it (constant-steer runs at 10-30 m/s, a_y about 2 m/s^2:
  :func:`pipelines.esp.table.fit_characteristic_speed`);
- the feed-forward's preview time ``T_ff = T_0 + T_1 v`` by the difference of the cars' yaw-response
  delays (the 2-DOF bicycle model's mean delay, :func:`pipelines.esp.controller.bicycle_yaw_lag_s`), fitted
  by a straight line in speed over the test speeds: a car that answers the steering later is steered
  earlier by that much.

On the car it was tuned on the adapted driver is the fixed one (both differences are 0).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from pipelines.esp.controller import bicycle_yaw_lag_s
from pipelines.esp.manoeuvres import (
    D_FEED_FORWARD_T0,
    D_FEED_FORWARD_T1,
    D_UNDERSTEER_GRADIENT,
    DEFAULT_DRIVER,
)
from pipelines.esp.plant import PlantParameters

DRIVERS = ("fixed", "adapted")
STEADY_STATE_SPEEDS_MPS = (10.0, 15.0, 20.0, 25.0, 30.0)  # the gain table's v_ch runs


def steady_state_understeer_gradient(plant: PlantParameters) -> float:
    """``K_us = L / v_ch^2`` [rad/(m/s^2)] of ``plant`` from constant-steer runs at 10-30 m/s (a_y about
    2 m/s^2), ``v_ch`` fitted as the gain table fits it (paper sec. 4: ``r = v delta / (L (1 + (v/v_ch)^2))``)."""
    from pipelines.esp.table import fit_characteristic_speed, steady_state_yaw_rates

    speeds = np.array(STEADY_STATE_SPEEDS_MPS)
    deltas, rates = steady_state_yaw_rates(plant, speeds)
    characteristic_speed = fit_characteristic_speed(speeds, deltas, rates, plant.wheelbase_m)
    return plant.wheelbase_m / characteristic_speed**2


def yaw_response_delay_s(plant: PlantParameters, speed_mps: float) -> float:
    """The 2-DOF bicycle model's yaw-response delay of ``plant`` at ``speed_mps`` [s] (its mass, yaw
    inertia, CG and axle cornering stiffnesses; :func:`pipelines.esp.controller.bicycle_yaw_lag_s`)."""
    front, rear = plant.axle_cornering_stiffness_N_per_rad()
    a = plant.front_axle_to_cg_m
    return float(bicycle_yaw_lag_s(speed_mps, plant.mass_kg, plant.yaw_inertia_kg_m2, a, plant.wheelbase_m - a,
                                   front, rear))


def adapted_driver(plant: PlantParameters, tuned_on: PlantParameters, driver: np.ndarray = DEFAULT_DRIVER,
                   speeds_mps: Sequence[float] = tuple(np.arange(40.0, 120.0 + 1e-9, 2.0) / 3.6)) -> np.ndarray:
    """``driver`` (tuned on ``tuned_on``) after learning ``plant``: its feed-forward understeer gradient
    shifted by ``K_us(plant) - K_us(tuned_on)`` and its feed-forward preview ``T_0 + T_1 v`` by the
    least-squares line through the yaw-response delay differences at ``speeds_mps`` [m/s] (module doc).
    Returns a new driver array (same slots as ``driver``)."""
    adapted = np.array(driver, dtype=float)
    if plant == tuned_on:
        return adapted
    adapted[D_UNDERSTEER_GRADIENT] += (steady_state_understeer_gradient(plant)
                                       - steady_state_understeer_gradient(tuned_on))
    speeds = np.asarray(speeds_mps, dtype=float)
    delay = np.array([yaw_response_delay_s(plant, v) - yaw_response_delay_s(tuned_on, v) for v in speeds])
    slope, intercept = np.polyfit(speeds, delay, 1)
    adapted[D_FEED_FORWARD_T0] += intercept
    adapted[D_FEED_FORWARD_T1] += slope
    return adapted


def driver_for(name: str, plant: PlantParameters, tuned_on: PlantParameters) -> np.ndarray:
    """The driver array of a study's driver setting: ``fixed`` (:data:`DEFAULT_DRIVER`, tuned once on the
    unloaded car) or ``adapted`` (:func:`adapted_driver` to ``plant``)."""
    if name == "fixed":
        return np.array(DEFAULT_DRIVER, dtype=float)
    if name == "adapted":
        return adapted_driver(plant, tuned_on)
    raise ValueError(f"unknown driver {name!r}; expected one of {', '.join(DRIVERS)}")
