"""Tier (c): the plant FMU with ``model = full`` (the swinging body), through the master, against references.

The full model's physics is ``tests/test_full_model.py``'s; here: the FMU integrates those equations
as a tight integration does, the simplified plant's body outputs, the body falling over, and the
controller's odometry (11) with the body rate the plant feeds it.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from cosim.config import RunConfig
from cosim.experiment import run
from cosim.master import SimulationResult
from fmu_src import mk_full_model as fm
from fmu_src import mk_model as mk
from fmu_src import mk_sensors
from fmu_src.mk_settings import full_robot
from fmu_src.mk_variables import PLANT, parameter_defaults

pytestmark = pytest.mark.pythonfmu_binary

TS = 0.01  # s: the controller's default period, and the base step
PAPER = full_robot(parameter_defaults(PLANT, model=1))
LAW = mk.ControlLaw(mk.coefficients(mk.PAPER_ROBOT), **mk.PAPER_CONTROLLER._asdict())


def _full_run(fmus: dict[str, Path], stop: float, **plant: float) -> SimulationResult:
    config = RunConfig(dt=TS, stop_time=stop, parameters={"plant": {"model": 1, **plant}})
    return run(config, fmus).simulation


def _tight_reference(stop: float) -> np.ndarray:
    """The paper's circle with the sampled simplified controller (true state, alpha = 0 in its model) on the
    full model integrated by DOP853 at rtol = atol = 1e-12 between samples, torques clipped at 1.5 N·m."""
    s = np.zeros(8)
    rows = [s]
    for k in range(round(stop / TS)):
        t = k * TS
        theta = mk.theta_of(s[2], s[3], PAPER.R, PAPER.d)
        (u1, u2), _ = mk.control(LAW, s[0], s[1], theta, s[5], s[6], mk.circle(t))
        u1, u2 = min(max(u1, -1.5), 1.5), min(max(u2, -1.5), 1.5)
        sol = solve_ivp(
            lambda _t, y, u1=u1, u2=u2: fm.derivatives(y, u1, u2, PAPER),
            (t, t + TS),
            s,
            method="DOP853",
            rtol=1e-12,
            atol=1e-12,
        )
        s = sol.y[:, -1]
        rows.append(s)
    return np.array(rows)


def _deviation(sim: SimulationResult, ref: np.ndarray) -> tuple[float, float]:
    """Largest deviation of the position [m] and of the body angle [rad] from the reference."""
    position = np.hypot(sim.column("plant.x") - ref[:, 0], sim.column("plant.y") - ref[:, 1]).max()
    return float(position), float(np.abs(sim.column("plant.alpha_body") - ref[:, 4]).max())


def test_full_plant_against_a_tight_integration(fmus: dict[str, Path]) -> None:
    """The FMU's RK4 on the full model against DOP853 (rtol 1e-12) with the same sampled controller, 32 s circle.

    The bound is the simplified plant's (``test_master``: 1e-6 m over the circle), and 1e-6 rad for alpha.
    Measured: at h_max = 0.002 (the README's rule for the full model) 1.7e-8 m and 3.2e-8 rad; at the
    default h_max = 0.01, 1.1e-5 m and 2.0e-5 rad — above the bound, which is why the rule exists; the ratio
    (~650) is RK4's fourth order (5⁴ = 625).
    """
    ref = _tight_reference(32.0)
    fine = _full_run(fmus, 32.0, h_max=0.002)
    coarse = _full_run(fmus, 32.0)
    assert fine.status == coarse.status == "ok"
    fine_position, fine_alpha = _deviation(fine, ref)
    coarse_position, coarse_alpha = _deviation(coarse, ref)
    assert coarse_alpha > 1e-6
    assert fine_position < 1e-6
    assert fine_alpha < 1e-6
    assert coarse_position > 1e-6  # the default h_max misses the bound with the full model
    assert math.log(coarse_position / fine_position) / math.log(5.0) == pytest.approx(4.0, abs=0.2)
    rate = np.abs(fine.column("plant.alpha_dot") - ref[:, 7] / PAPER.R).max()  # eta3 = R·dalpha/dt
    assert rate < 1e-5  # measured 3.3e-7 rad/s
    assert np.abs(ref[:, 4]).max() > 0.1  # the body does swing: the comparison covers the coupling


def test_the_simplified_plant_outputs_its_frozen_angle(fmus: dict[str, Path]) -> None:
    """alpha_body = -alpha (the paper's N has the opposite sense to the full model's), alpha_dot = 0."""
    sim = run(RunConfig(dt=TS, stop_time=0.5, parameters={"plant": {"alpha": 0.3}}), fmus).simulation
    assert sim.status == "ok"
    assert np.all(sim.column("plant.alpha_body") == -0.3)
    assert np.all(sim.column("plant.alpha_dot") == 0.0)
    default = run(RunConfig(dt=TS, stop_time=0.5), fmus).simulation
    assert np.all(default.column("plant.alpha_body") == 0.0)
    assert not np.any(np.signbit(default.column("plant.alpha_body")))  # +0.0, not -0.0


def test_the_full_plant_starts_where_it_is_told(fmus: dict[str, Path]) -> None:
    sim = _full_run(fmus, 0.5, alpha0=0.2, alpha_dot0=-0.5, h_max=0.002)
    assert sim.status == "ok"
    assert sim.column("plant.alpha_body")[0] == 0.2
    assert sim.column("plant.alpha_dot")[0] == -0.5
    # the body swings back toward hanging (gravity): mc·g·l·sin(alpha) pulls it down
    assert sim.column("plant.alpha_body")[-1] < 0.2


def test_the_body_falling_over_fails_the_run_honestly(fmus: dict[str, Path]) -> None:
    """Started near the horizontal and swinging up, the body passes pi/2 in the second step: a failed run."""
    sim = _full_run(fmus, 2.0, alpha0=1.4, alpha_dot0=10.0, h_max=0.002)
    assert sim.status == "failed"
    assert sim.message is not None
    assert sim.message.startswith("plant: the body fell over: |alpha| = ")
    assert "reached pi/2" in sim.message
    assert len(sim.data) == 2  # t = 0 and 0.01: the step that reached pi/2 published nothing
    assert np.all(np.isfinite(sim.data))
    assert np.abs(sim.column("plant.alpha_body")).max() < math.pi / 2


def test_a_body_centred_on_the_axle_spins_over(fmus: dict[str, Path]) -> None:
    """l = 0 is allowed, but nothing makes such a body hang: the motors' reaction spins it (mc·rc²·α̈ = −(u1 + u2)).

    Under the paper's controller on the circle it passes pi/2 at t = 0.502 s (measured): a failed run that says
    so, the rows before it finite.
    """
    config = RunConfig(
        dt=TS, stop_time=2.0, parameters={"plant": {"model": 1, "l": 0.0, "h_max": 0.002}, "controller": {"l": 0.0}}
    )
    sim = run(config, fmus).simulation
    assert sim.status == "failed"
    assert sim.message is not None
    assert sim.message.startswith("plant: the body fell over")
    assert np.all(np.isfinite(sim.data))
    assert 0.4 < sim.column("time")[-1] < 0.6


def _odometry_error(sim: SimulationResult, body_term: bool) -> float:
    """Largest |odometry - true position| [m] recomputed from the recorded rows (the controller samples each)."""
    phi1, phi2, rate = sim.column("plant.phi1"), sim.column("plant.phi2"), sim.column("plant.alpha_dot")
    x, y = sim.column("plant.x"), sim.column("plant.y")
    o = mk_sensors.odometry_start(0.0, 0.0, 0.0, phi1[0], phi2[0])
    worst = 0.0
    for k in range(1, len(phi1)):
        dalpha = 0.5 * (rate[k - 1] + rate[k]) * TS if body_term else 0.0
        o = mk_sensors.odometry_update(o, phi1[k], phi2[k], PAPER.R, PAPER.d, 0.0, (phi1[0], phi2[0]), dalpha)
        worst = max(worst, math.hypot(o.x - x[k], o.y - y[k]))
    return worst


def test_the_odometry_uses_the_body_rate(fmus: dict[str, Path]) -> None:
    """Odometry (11) with R·dalpha/dt: the full plant's body turns the wheels relative to it.

    Measured on the circle, h_max = 0.002: the controller's pose error 1.9e-4 m, equal to the body term's
    recomputation here; without the term the wheels' angles relative to the swinging body put the estimate
    0.20 m off.  With the simplified plant (alpha_dot = 0) both are the simplified odometry's 1.4e-5 m.
    """
    parameters = {"plant": {"model": 1, "h_max": 0.002}, "controller": {"feedback": 1}}
    sim = run(RunConfig(dt=TS, stop_time=32.0, parameters=parameters), fmus).simulation
    assert sim.status == "ok"
    reported = sim.column("controller.pose_error_max")[-1]
    # the same float operations in the same order, but the recorded rows are the plant's outputs: round-off
    assert reported == pytest.approx(_odometry_error(sim, body_term=True), rel=1e-9)
    assert reported < 1e-3
    assert _odometry_error(sim, body_term=False) > 0.1
