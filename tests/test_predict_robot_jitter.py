"""The robot's loop with sampling jitter (``cosim.predict.robot``, module docstring 5), checked independently.

* against the full co-simulation (the real FMUs through the project's master) with true-state feedback on
  the Lissajous figure, several seeds of the controller's jitter;
* against a Monte-Carlo of the same linear model (the variational equations along the nominal motion, the
  law's Jacobian at the jittered instants), written here from its definition and simulated path by path;
* the limit of no jitter: the periodic prediction.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from cosim.config import RunConfig
from cosim.experiment import run
from cosim.mk_metrics import window_rms
from cosim.predict.linear import Timing
from cosim.predict.robot import (
    REFERENCES,
    Loop,
    input_matrix,
    law_jacobian,
    law_torques,
    nominal,
    plant_jacobian,
    predict,
)
from fmu_src import mk_model

ROBOT, GAINS = mk_model.PAPER_ROBOT, mk_model.PAPER_CONTROLLER
DISTRIBUTIONS = {"uniform": 0, "normal": 1}  # mk_variables.JITTER_DISTRIBUTIONS


def _cosim(fmus: dict[str, Path], Ts: float, delay: float, jitter: float, distribution: str, seed: int) -> float:
    """The co-simulated RMS of |ζ − ζ_d| over 16..80 s: Lissajous, true-state feedback, dt = 1 ms."""
    config = RunConfig(
        dt=0.001,
        stop_time=80.0,
        steps={"controller": Ts},
        parameters={
            "controller": {
                "trajectory": mk_model.TRAJECTORIES["lissajous"],
                "delay": delay,
                "jitter": jitter,
                "jitter_distribution": DISTRIBUTIONS[distribution],
                "seed": seed,
            }
        },
    )
    result = run(config, fmus)
    assert result.ok
    assert result.metrics["missed_samples"] == 0
    return window_rms(result.simulation, config.values(), 16.0, 80.0)


@pytest.mark.parametrize(("delay", "distribution"), [(0.01, "uniform"), (0.0, "normal")])
def test_the_prediction_with_jitter_against_the_cosimulation(
    fmus: dict[str, Path], delay: float, distribution: str
) -> None:
    """Ts = 40 ms, J = 20 ms: the mean over 4 seeds of the co-simulated RMS within the derived tolerance.

    The co-simulated RMS over 64 s is itself random (one draw of the jitter's sequence per seed): its
    seed-to-seed standard deviation s (measured: 1.2e-3 relative for the uniform jitter with τ = 10 ms,
    1.6e-3 for the half-normal) gives the standard error s/2 of the mean of 4 seeds; the prediction is
    compared with 4 of them.  On top, as without jitter (``test_predict_robot``), the neglected
    second-order terms, 3·rel of the prediction with rel = max|δθ| + max|δη|/min|v*| (about 2e-3 here).
    The discretisation of the jitter into 8 midpoint bins makes the jitter's variance 1/64 too small: a
    relative error of the jitter's part of the mean square (5 % of it here) of 1.6 %, under 0.1 % of
    the RMS, within 3·rel.  Measured: the prediction within 0.03 % (uniform) and 0.01 % (half-normal) of
    the seeds' mean, where the jitter itself moves the RMS by 2.4 % and 2.0 % from the periodic
    prediction: that the tolerance is below half the jitter's effect is checked, so a prediction that
    left out the jitter, or half of its effect, would fail.
    """
    Ts, J = 0.04, 0.02
    loop = Loop(Ts=Ts, delay=delay, dt=0.001, window=(16.0, 80.0), jitter=J, jitter_distribution=distribution)
    pred = predict(loop)
    periodic = predict(Loop(Ts=Ts, delay=delay, dt=0.001, window=(16.0, 80.0)))
    assert pred.stable
    assert not pred.saturates
    measured = np.array([_cosim(fmus, Ts, delay, J, distribution, seed) for seed in (1, 2, 3, 4)])
    spread = float(np.std(measured, ddof=1))
    assert spread > 0.0  # the seeds do draw different instants
    nom = nominal(REFERENCES["lissajous"], ROBOT, ROBOT, GAINS)
    z = nom.state(np.linspace(nom.t0, nom.t0 + nom.period, 6401))
    v_min = float(np.min(np.abs(z[3] + z[4])))
    dev = periodic.deviation
    rel = float(np.max(np.abs(dev[:, 2])) + np.max(np.abs(dev[:, 3:])) / v_min)
    tol = 4.0 * spread / math.sqrt(measured.size) + 3.0 * rel * pred.error_rms
    effect = abs(float(np.mean(measured)) - periodic.error_rms)
    assert tol < 0.5 * effect  # the jitter's effect is resolved
    assert abs(float(np.mean(measured)) - pred.error_rms) < tol


def _linear_monte_carlo(
    Ts: float, delay: float, jitter: float, distribution: str, paths: int, h: float, seed: int
) -> np.ndarray:
    """Each path's mean square of δζ over [64, 128) s: the linearised loop with jitter, simulated path by path.

    Written from the model's definition, not from the prediction's matrices: the deviation δz from the
    nominal motion obeys δż = A(t)·δz + B·(u_held − u*(t)) (``plant_jacobian``, ``input_matrix``, by RK4
    with steps ``h`` on a common grid), the controller samples at t_k = k·Ts + j_k with j_k drawn i.i.d. from
    ``Timing.sampling_jitter``'s discrete distribution (its values on the grid), computes
    u_k = u*(t_k) + K(t_k)·δz(t_k) (``law_jacobian`` at the jittered instant) and releases it at t_k + τ;
    δζ = C(θ*(t))·δz on the grid (ζ* − ζ_d, below 1e-9 m, left out).  The paths start on the nominal at
    56 s: the loop forgets its start by 64 s (it contracts by ~1e-4 per second).
    """
    timing = Timing.sampling_jitter(Ts, jitter, delay, distribution, 8)
    values = np.array([m.sample for m in timing.modes])
    probs = np.array([m.probability for m in timing.modes])
    steps_of = np.rint(values / h).astype(int)
    assert np.allclose(steps_of * h, values, rtol=0, atol=1e-12)  # the jitter's values are on the grid
    per_sample, per_delay = round(Ts / h), round(delay / h)
    nom = nominal(REFERENCES["lissajous"], ROBOT, ROBOT, GAINS)
    ref = REFERENCES["lissajous"]
    t_begin, t_start, t_end = 56.0, 64.0, 128.0
    n_steps = round((t_end - t_begin) / h)
    grid = t_begin + h * np.arange(n_steps + 1)
    mids = grid[:-1] + 0.5 * h
    A_grid = plant_jacobian(nom.state(grid), nom.plant)  # (n+1, 5, 5)
    A_mid = plant_jacobian(nom.state(mids), nom.plant)
    u_grid = law_torques(nom.law, nom.state(grid), ref.at(grid))[0].T  # u*(t) (n+1, 2)
    u_mid = law_torques(nom.law, nom.state(mids), ref.at(mids))[0].T
    B = input_matrix(nom.plant)
    theta = nom.state(grid)[2]
    e, delta = GAINS.e, GAINS.delta
    C = np.zeros((grid.size, 2, 5))
    C[:, 0, 0] = C[:, 1, 1] = 1.0
    C[:, 0, 2], C[:, 1, 2] = -e * np.sin(theta + delta), e * np.cos(theta + delta)
    rng = np.random.default_rng(seed)
    n_samples = n_steps // per_sample + 2
    draws = rng.choice(values.size, size=(n_samples, paths), p=probs)
    sample_at = per_sample * np.arange(n_samples)[:, None] + steps_of[draws]  # grid index of each path's t_k
    tk = grid[0] + h * sample_at
    u_k, K_k = law_jacobian(nom.law, nom.state(tk.ravel()), ref.at(tk.ravel()))
    u_k, K_k = u_k.T.reshape(n_samples, paths, 2), K_k.reshape(n_samples, paths, 2, 5)
    dz = np.zeros((paths, 5))
    held = np.repeat(nom.torque(np.array([t_begin - Ts])).T, paths, axis=0)  # the torque before the first sample
    pending = held.copy()
    release = np.full(paths, -1)
    k_next = np.zeros(paths, dtype=int)
    sums = np.zeros(paths)
    count = 0
    rows = np.arange(paths)
    for i in range(n_steps):
        due = sample_at[k_next, rows] == i
        if np.any(due):
            k = k_next[due]
            pending[due] = u_k[k, rows[due]] + np.einsum("pij,pj->pi", K_k[k, rows[due]], dz[due])
            release[due] = i + per_delay
            k_next[due] += 1
        out = release == i
        held[out] = pending[out]
        if grid[i] >= t_start - 1e-9:
            zeta = dz @ C[i].T
            sums += np.sum(zeta**2, axis=1)
            count += 1

        def f(x: np.ndarray, A: np.ndarray, u: np.ndarray) -> np.ndarray:
            return x @ A.T + (held - u) @ B.T

        k1 = f(dz, A_grid[i], u_grid[i])
        k2 = f(dz + 0.5 * h * k1, A_mid[i], u_mid[i])
        k3 = f(dz + 0.5 * h * k2, A_mid[i], u_mid[i])
        k4 = f(dz + h * k3, A_grid[i + 1], u_grid[i + 1])
        dz = dz + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return sums / count


def test_the_prediction_with_jitter_against_a_monte_carlo_of_the_linear_model() -> None:
    """Ts = 40 ms, τ = 10 ms, J = 20 ms (uniform, 8 values on a 1.25 ms grid): 24 paths over one period.

    The same linear model, so they differ by the Monte-Carlo's sampling error and the two integrations:
    RK4 at 1.25 ms here and at 2 ms in the prediction, on a motion whose fastest rate is some 10 /s
    ((h·10/s)⁴ ~ 1e-7 relative), the rectangle rule over the grid here against the trapezoid over the
    prediction's nodes (the same over a whole period, up to O(h²) of the intersample ripple: 1e-6).
    Tolerance: 5 standard errors of the paths' mean (from their spread) plus 1e-5 relative for both
    integrations.  The prediction's stochastic part is checked to be there: the paths do differ.
    """
    Ts, delay, J = 0.04, 0.01, 0.02
    pred = predict(Loop(Ts=Ts, delay=delay, window=(64.0, 128.0), jitter=J))
    ms = _linear_monte_carlo(Ts, delay, J, "uniform", 24, 0.00125, seed=5)
    se = float(np.std(ms, ddof=1) / math.sqrt(ms.size))
    assert se > 0.0
    assert abs(float(np.mean(ms)) - pred.error_rms**2) < 5 * se + 1e-5 * pred.error_rms**2
    periodic = predict(Loop(Ts=Ts, delay=delay, window=(64.0, 128.0)))
    assert abs(float(np.mean(ms)) - periodic.error_rms**2) > 20 * (5 * se + 1e-5 * pred.error_rms**2)


def test_without_jitter_the_prediction_is_the_periodic_one() -> None:
    """J → 0: the jittered prediction tends to the periodic one, its difference shrinking as J² (the variance).

    A bound J moves the mean of the sampling instant by J/2 (a shift of the whole sampling grid, which
    over a whole period of the reference changes nothing to first order) and spreads it by J²/12: the
    difference is of second order in J.  Measured: 1e-3 → 1e-4 s shrinks it by 100 ± 3 (between 1e-4 and
    1e-5 s the difference reaches the two integrations' own, 1e-9 relative: a different RK4 grid).
    """
    Ts, window = 0.04, (16.0, 80.0)
    periodic = predict(Loop(Ts=Ts, window=window)).error_rms
    diffs = [abs(predict(Loop(Ts=Ts, window=window, jitter=J)).error_rms - periodic) for J in (1e-3, 1e-4)]
    assert diffs[0] < 1e-3 * periodic
    assert 80.0 < diffs[0] / diffs[1] < 120.0


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"jitter": 0.04}, "jitter = 0.04 is not allowed: 0 <= jitter < Ts = 0.04 s"),
        ({"jitter": 0.03, "delay": 0.02}, "jitter + delay must be <= Ts"),
        ({"jitter": 0.01, "feedback": "odometry"}, "jitter with odometry feedback or a DAC is not modelled"),
        ({"jitter": 0.01, "dac_bits": 10}, "jitter with odometry feedback or a DAC is not modelled"),
        ({"jitter": 0.01, "jitter_distribution": "poisson"}, "jitter_distribution = 'poisson' is not allowed"),
    ],
)
def test_a_jitter_the_model_cannot_predict_is_one_line(changes: dict[str, object], message: str) -> None:
    with pytest.raises(ValueError, match=re.escape(message)) as err:
        predict(Loop(Ts=0.04, **changes))  # type: ignore[arg-type]
    assert "\n" not in str(err.value)


@pytest.mark.parametrize(("Ts", "delay"), [(0.25, 0.0), (0.4, 0.0), (0.5, 0.0), (0.2, 0.1999)])
def test_mean_square_stability_with_a_small_jitter_is_the_periodic_loops(Ts: float, delay: float) -> None:
    """J = 1e-4 s: the loop's mean-square spectral radius (its square root) tends to the periodic spectral radius.

    The periodic loop's stability is checked against closed forms in ``test_predict_robot`` (the double
    integrator with ZOH: Ts < 0.4 s without delay; with a one-sample delay the cubic's roots); on the
    Lissajous figure 0.25 s is stable, 0.4 s, 0.5 s and 0.2 s with a sample's delay are not.  A jitter of
    1e-4 s moves the radius per sample by O(J/Ts) at most (measured: below 3e-4 relative, in the case
    with the delay where J/Ts is 5e-4): 1e-3.
    """
    periodic = predict(Loop(Ts=Ts, delay=delay))
    jittered = predict(Loop(Ts=Ts, delay=delay, jitter=1e-4))
    assert jittered.stable == periodic.stable
    assert jittered.spectral_radius_per_sample == pytest.approx(periodic.spectral_radius_per_sample, rel=1e-3)
    assert math.isfinite(jittered.error_rms) == periodic.stable


def test_an_unforced_unstable_loop_with_jitter_is_unstable() -> None:
    """At rest (nothing forces the loop: its moments stay at the nominal) with Ts = 0.45 s, beyond the double
    integrator's limit of 0.4 s: the mean-square recursion must say unstable, as the periodic loop does."""
    from cosim.predict.robot import ReferenceSpec

    Ts = 0.45
    rest = ReferenceSpec("rest", lambda _t: ((0.3, 0.2), (0.0, 0.0), (0.0, 0.0)), period=Ts, theta_rest=0.4)
    flat = ROBOT._replace(k1=0.0)
    periodic = predict(Loop(Ts=Ts, trajectory=rest, plant=flat, u_max=1e9))
    jittered = predict(Loop(Ts=Ts, trajectory=rest, plant=flat, u_max=1e9, jitter=1e-4))
    assert not periodic.stable
    assert not jittered.stable
    assert jittered.spectral_radius_per_sample == pytest.approx(periodic.spectral_radius_per_sample, rel=1e-3)
