"""Figures in the style of the paper's Fig. 5-8: the gain table over mass, yaw rate against its
reference, and the trajectory against the cones.  Each returns a matplotlib Figure (Agg)."""

from __future__ import annotations

import math

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from pipelines.esp.cases import CaseResult
from pipelines.esp.manoeuvres import LaneChangeCourse
from pipelines.esp.metrics import brake_yaw_moment_N_m
from pipelines.esp.study import EspStudy, LaneChangeTraces
from pipelines.esp.table import GainTable


def gain_table_figure(table: GainTable) -> Figure:
    """Fig. 5 style: v_ch and the PID gains over mass."""
    masses = np.array([e.mass_kg for e in table.entries])
    fig, axes = plt.subplots(2, 2, figsize=(9, 6), sharex=True)
    panels = ((axes[0, 0], "characteristic_speed_mps", "v_ch [m/s]"), (axes[0, 1], "kp", "K_p [N m s/rad]"),
              (axes[1, 0], "ki", "K_i [N m/rad]"), (axes[1, 1], "kd", "K_d [N m s^2/rad]"))
    for ax, name, label in panels:
        ax.plot(masses, [getattr(e, name) for e in table.entries], "o-")
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("vehicle mass [kg]")
    fig.suptitle(f"Gain table by trajectory optimisation: {table.vehicle}")
    fig.tight_layout()
    return fig


def yaw_rate_figure(case: CaseResult) -> Figure:
    """Fig. 6-8 style: yaw rate and reference over time, steering and brake torques below."""
    sim = case.simulation
    t = sim.column("time")
    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    axes[0].plot(t, sim.column("yaw_rate"), label="yaw rate")
    axes[0].plot(t, sim.column("yaw_rate_reference"), "--", label="reference (ESP)")
    axes[0].set_ylabel("yaw rate [rad/s]")
    axes[0].legend(loc="upper right")
    axes[1].plot(t, np.degrees(sim.column("steering_wheel_angle")), label="steering wheel")
    axes[1].plot(t, np.degrees(sim.column("sideslip")) * 10, label="sideslip x 10")
    axes[1].set_ylabel("[deg]")
    axes[1].legend(loc="upper right")
    for name in ("brake_fl", "brake_fr", "brake_rl", "brake_rr"):
        axes[2].plot(t, sim.column(name), label=name[-2:].upper())
    axes[2].set_ylabel("brake torque [N m]")
    axes[2].set_xlabel("time [s]")
    axes[2].legend(loc="upper right", ncol=4)
    for ax in axes:
        ax.grid(True, alpha=0.3)
    verdict = "pass" if case.metrics.passed else "FAIL"
    fig.suptitle(f"{case.spec.maneuver}: {case.spec.label} — {verdict}", fontsize=10)
    fig.tight_layout()
    return fig


def trajectory_figure(cases: list[CaseResult], title: str = "") -> Figure:
    """Trajectories of the CG against the ISO 3888-2 lanes and cones (the paper's Fig. 7-8 paths)."""
    fig, ax = plt.subplots(figsize=(10, 4.5))
    if cases:
        course = LaneChangeCourse(cases[0].plant.vehicle_width_m)
        cones = course.cones()
        ax.plot(cones[:, 0], cones[:, 1], "^", color="orange", markersize=5, label="cones (ISO 3888-2)")
    for case in cases:
        sim = case.simulation
        style = "-" if case.metrics.passed else ":"
        ax.plot(sim.column("x"), sim.column("y"), style, label=f"{case.spec.label} ({'pass' if case.metrics.passed else 'fail'})")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_xlim(-20, 140)
    ax.set_ylim(-8, 12)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="upper right")
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    return fig


def sine_with_dwell_figure(case: CaseResult) -> Figure:
    """Yaw-rate ratios per amplitude against the FMVSS 126 limits."""
    fig, ax = plt.subplots(figsize=(7, 4))
    amplitude_a = case.extras.get("amplitude_a_rad", float("nan"))
    factors = [m.amplitude_rad / amplitude_a for m in case.amplitude_metrics]
    ax.plot(factors, [100 * m.yaw_rate_ratio_1s for m in case.amplitude_metrics], "o-", label="COS + 1.0 s")
    ax.plot(factors, [100 * m.yaw_rate_ratio_175s for m in case.amplitude_metrics], "s-", label="COS + 1.75 s")
    ax.axhline(35, color="C0", ls="--", lw=0.8)
    ax.axhline(20, color="C1", ls="--", lw=0.8)
    ax.set_xlabel("steering amplitude [A]")
    ax.set_ylabel("yaw rate / first peak [%]")
    ax.set_title(f"sine with dwell: {case.spec.label} (A = {math.degrees(amplitude_a):.1f} deg)", fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    return fig


CASE_STYLES = {"no_esp": ("0.55", 0.9), "esp_nominal": ("C0", 1.5), "esp_lac": ("C3", 1.5)}
CASE_LABELS = {"no_esp": "no ESP", "esp_nominal": "ESP, nominal model", "esp_lac": "ESP with LAC"}


def lac_lane_change_figure(traces: LaneChangeTraces) -> Figure:
    """Why ESP nominal and ESP with LAC differ in a closed-loop lane change (ISO 3888-1/-2), at the speed
    where one passes and the other fails (:func:`pipelines.esp.study.trace_speed_kmh`): the path against
    the cones (the cones each case hit marked in its colour), yaw rate with each case's reference
    (dashed) and ``a_y / v`` (dotted, the yaw rate of steady cornering at the achieved lateral
    acceleration), the driver's steering-wheel angle, and the brakes' yaw moment about the CG
    (:func:`pipelines.esp.metrics.brake_yaw_moment_N_m`, positive to the left)."""
    fig, axes = plt.subplots(4, 1, figsize=(9, 11))
    cones = traces.cones
    axes[0].plot(cones[:, 0], cones[:, 1], "^", color="orange", markersize=4, label="cones")
    for case, (colour, width) in CASE_STYLES.items():
        sim = traces.simulations.get(case)
        if sim is None:
            continue
        metric = traces.metrics[case]
        label = f"{CASE_LABELS[case]}: {'pass' if metric.passed else f'{metric.cones_hit} cone(s) hit'}"
        hit = cones[traces.cones_hit[case]]
        axes[0].plot(sim.column("x"), sim.column("y"), color=colour, lw=width, label=label)
        axes[0].plot(hit[:, 0], hit[:, 1], "x", color=colour, markersize=7, mew=1.5)
        t = sim.column("time")
        axes[1].plot(t, sim.column("yaw_rate"), color=colour, lw=width, label=CASE_LABELS[case])
        if case != "no_esp":
            axes[1].plot(t, sim.column("yaw_rate_reference"), "--", color=colour, lw=0.9)
        axes[1].plot(t, sim.column("lateral_acceleration") / np.maximum(sim.column("vx"), 1.0), ":", color=colour,
                     lw=0.9)
        axes[2].plot(t, np.degrees(sim.column("steering_wheel_angle")), color=colour, lw=width)
        axes[3].plot(t, brake_yaw_moment_N_m(sim, traces.plant) / 1e3, color=colour, lw=width)
    axes[0].set_xlabel("x [m] (x: cones hit)")
    axes[0].set_ylabel("y [m]")
    axes[0].legend(fontsize=8, loc="upper right")
    axes[1].set_ylabel("yaw rate [rad/s]\n(dashed: reference, dotted: a_y/v)")
    axes[1].legend(fontsize=8, loc="upper right")
    axes[2].set_ylabel("steering wheel [deg]")
    axes[3].set_ylabel("brake yaw moment [kN m]\n(+: to the left)")
    axes[3].set_xlabel("time [s]")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    fig.suptitle(f"{traces.manoeuvre} at {traces.speed_kmh:g} km/h, {traces.extra_load_kg:g} kg extra load: "
                 "ESP nominal vs ESP with LAC", fontsize=10)
    fig.tight_layout()
    return fig


def lac_overlay_figure(study: EspStudy, extra_load_kg: float = 500.0, manoeuvre: str = "dlc") -> Figure:
    """ESP nominal vs ESP with LAC (and without ESP, thin) at one load: yaw rate with each case's
    reference, sideslip, and the path (lane changes) or the lateral displacement (sine with dwell).
    The closed-loop lane changes (ISO 3888-1/-2) with their runs in ``study.traces``: the
    :func:`lac_lane_change_figure` at the speed where the two ESP cases differ."""
    traces = study.traces.get((manoeuvre, float(extra_load_kg)))
    if traces is not None:
        return lac_lane_change_figure(traces)
    fig, axes = plt.subplots(3, 1, figsize=(8, 8))
    styles = {"no_esp": ("0.6", "-", 0.8), "esp_nominal": ("C0", "-", 1.5), "esp_lac": ("C3", "-", 1.5)}
    labels = {"no_esp": "no ESP", "esp_nominal": "ESP, nominal model", "esp_lac": "ESP with LAC"}
    for case, (colour, line, width) in styles.items():
        sim = study.simulations.get((manoeuvre, extra_load_kg, case))
        if sim is None:
            continue
        result = study.case(manoeuvre, extra_load_kg, case)
        label = f"{labels[case]} ({'pass' if result.passed else 'fail'})"
        t = sim.column("time")
        axes[0].plot(t, sim.column("yaw_rate"), line, color=colour, lw=width, label=label)
        if case != "no_esp":
            axes[0].plot(t, sim.column("yaw_rate_reference"), "--", color=colour, lw=0.8)
        axes[1].plot(t, np.degrees(sim.column("sideslip")), line, color=colour, lw=width, label=label)
        axes[2].plot(sim.column("x"), sim.column("y"), line, color=colour, lw=width, label=label)
    if manoeuvre != "sine-dwell":
        from pipelines.esp.manoeuvres import course_of

        cones = course_of(manoeuvre, study.vehicle_width_m).cones()
        axes[2].plot(cones[:, 0], cones[:, 1], "^", color="orange", markersize=4, label="cones")
    axes[0].set_ylabel("yaw rate [rad/s] (dashed: reference)")
    axes[1].set_ylabel("sideslip [deg]")
    axes[1].set_xlabel("time [s]")
    axes[2].set_xlabel("x [m]")
    axes[2].set_ylabel("y [m]")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=8, loc="upper right")
    axes[2].legend(fontsize=8, loc="upper left")
    fig.suptitle(f"{manoeuvre} at {study.speed_kmh:g} km/h, {extra_load_kg:g} kg extra load: LAC off / on", fontsize=10)
    fig.tight_layout()
    return fig
