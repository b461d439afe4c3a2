"""The robot's sampled loop linearised along the reference (``cosim.predict.robot``), checked independently.

* its parts against the project's own model and law (``fmu_src.mk_model``), by finite differences;
* the linearised interval map (Φ_k, Γ_k, d_k) against the nonlinear flow of ``mk_model.derivatives``
  integrated by scipy's DOP853, torques held;
* stability against the closed form of the double integrator with ZOH and the PD law (10), in the
  one case where the robot's sampled loop *is* that double integrator exactly;
* the prediction against the full co-simulation (the real FMUs through the project's master), true-state
  feedback, where the linear theory should hold.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from cosim.config import RunConfig
from cosim.experiment import run
from cosim.mk_metrics import reference, true_control_point, window_rms
from cosim.predict.robot import (
    REFERENCES,
    Loop,
    ReferenceSpec,
    input_matrix,
    law_jacobian,
    law_torques,
    linearise,
    nominal,
    plant_jacobian,
    plant_rhs,
    predict,
)
from fmu_src import mk_model

ROBOT, GAINS = mk_model.PAPER_ROBOT, mk_model.PAPER_CONTROLLER
#: A robot with every term of (4) present: a tilted body (Coriolis c_n != 0) and hub friction.
TILTED = ROBOT._replace(alpha=0.2, k1=0.08)


def _states(n: int, seed: int = 3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    z = rng.uniform(-1.0, 1.0, size=(5, n))
    z[2] *= math.pi
    return z


def _refs(n: int, seed: int = 4) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    return tuple(rng.uniform(-1.0, 1.0, size=n) for _ in range(6))


def _law(robot: mk_model.Robot, gains: mk_model.Controller = GAINS) -> mk_model.ControlLaw:
    return mk_model.ControlLaw(m=mk_model.coefficients(robot), **gains._asdict())


def _scalar_law(law: mk_model.ControlLaw, z: np.ndarray, ref: tuple[np.ndarray, ...], i: int) -> np.ndarray:
    r = [float(a[i]) for a in ref]
    (u1, u2), _ = mk_model.control(law, *(float(v) for v in z[:, i]), ((r[0], r[1]), (r[2], r[3]), (r[4], r[5])))
    return np.array([u1, u2])


def test_the_law_on_arrays_is_the_controllers_float64_law() -> None:
    """The same operations in the same order as ``mk_model.control``: equal but for numpy's sin/cos.

    numpy's and libm's sine may differ in the last bit; through the law (a few dozen operations on
    numbers of order 1..10) that is a relative difference of a few 1e-15: 1e-12 leaves room.
    """
    from fmu_src.mk_law import law_constants

    for robot in (ROBOT, TILTED):
        law = _law(robot, GAINS._replace(delta=0.3, e=0.15))
        z, ref = _states(64), _refs(64)
        u, _ = law_torques(law_constants(law), z, ref)
        for i in range(64):
            np.testing.assert_allclose(u[:, i], _scalar_law(law, z, ref, i), rtol=1e-12, atol=1e-12)


def test_the_laws_jacobian_against_central_differences_of_the_fmus_law() -> None:
    """K = ∂u/∂z against central differences of ``mk_model.control`` with a step of 1e-6.

    Truncation h²/6·|u'''| ~ 1e-12·|u'''| and round-off eps·|u|/h ~ 1e-10 for |u| ~ 1: 1e-7 is far above
    both and far below the entries of K (order 0.1..10).
    """
    from fmu_src.mk_law import law_constants

    law = _law(TILTED, GAINS._replace(delta=0.3))
    z, ref = _states(16), _refs(16)
    _, K = law_jacobian(law_constants(law), z, ref)
    h = 1e-6
    for i in range(16):
        for j in range(5):
            zp, zm = z.copy(), z.copy()
            zp[j, i] += h
            zm[j, i] -= h
            fd = (_scalar_law(law, zp, ref, i) - _scalar_law(law, zm, ref, i)) / (2 * h)
            np.testing.assert_allclose(K[i, :, j], fd, rtol=0, atol=1e-7)


def _six(z: np.ndarray, robot: mk_model.Robot) -> list[float]:
    """The plant's 6-state of a reduced state (x, y, θ, η1, η2[, σ]): φ2 − φ1 = (2d/R)θ, φ1 + φ2 = σ (default 0)."""
    half = robot.d / robot.R
    sigma = z[5] if len(z) > 5 else 0.0
    return [z[0], z[1], 0.5 * sigma - z[2] * half, 0.5 * sigma + z[2] * half, z[3], z[4]]


def _five(s: np.ndarray, robot: mk_model.Robot) -> np.ndarray:
    return np.array([s[0], s[1], mk_model.theta_of(s[2], s[3], robot.R, robot.d), s[4], s[5]])


def test_the_plants_jacobian_against_central_differences_of_the_fmus_model() -> None:
    """A(z) and B against central differences of ``mk_model.derivatives`` (1e-6 step; as above, 1e-7)."""
    c = mk_model.coefficients(TILTED)
    z = _states(8)
    A, B = plant_jacobian(z, c), input_matrix(c)
    u = np.array([0.3, -0.2])

    def f(zz: np.ndarray, uu: np.ndarray) -> np.ndarray:
        d = mk_model.derivatives(_six(zz, TILTED), uu[0], uu[1], c)
        return np.array([d[0], d[1], TILTED.R / (2 * TILTED.d) * (d[3] - d[2]), d[4], d[5]])

    h = 1e-6
    for i in range(8):
        np.testing.assert_allclose(plant_rhs(z[:, i], u, c), f(z[:, i], u), rtol=1e-13, atol=1e-14)
        for j in range(5):
            e = np.zeros(5)
            e[j] = h
            fd = (f(z[:, i] + e, u) - f(z[:, i] - e, u)) / (2 * h)
            np.testing.assert_allclose(A[i, :, j], fd, rtol=0, atol=1e-7)
        for j in range(2):
            e = np.zeros(2)
            e[j] = h
            fd = (f(z[:, i], u + e) - f(z[:, i], u - e)) / (2 * h)
            np.testing.assert_allclose(B[:, j], fd, rtol=0, atol=1e-7)


def test_the_nominal_motion_tracks_the_reference_and_is_periodic() -> None:
    """ζ*(t) = ζ_d(t) (the continuous loop started on the reference), the state periodic, the circle's torque constant.

    DOP853 at rtol = atol = 1e-12 over two periods: the error dynamics are stable, so the integration error
    stays near the tolerance; 1e-9 m (and 1e-9 in the state a period apart) is a thousand times that.
    """
    for name in ("circle", "lissajous"):
        nom = nominal(REFERENCES[name], ROBOT, ROBOT, GAINS)
        assert nom.tracking < 1e-9, name
        assert nom.periodicity < 1e-9, name
    circle = nominal(REFERENCES["circle"], ROBOT, ROBOT, GAINS)
    u = circle.torque(np.linspace(circle.t0, circle.t0 + 8.0, 801))
    # constant torques drive the robot round the circle: steady v and yaw rate, constant friction
    assert np.ptp(u, axis=1).max() < 1e-9 * np.abs(u).max()


def test_the_fast_dense_output_is_scipys() -> None:
    """The nominal's vectorised evaluation gives scipy's OdeSolution values: the same operations, so equal to 1 ulp."""
    nom = nominal(REFERENCES["lissajous"], ROBOT, ROBOT, GAINS)
    t = np.concatenate([np.random.default_rng(5).uniform(0.0, 2 * nom.period, 2000), nom.ode.ts[:50]])
    np.testing.assert_allclose(nom.solution(t), nom.ode(t), rtol=4e-16, atol=1e-300)


def _flow(robot: mk_model.Robot, z0: np.ndarray, pieces: list[tuple[float, float, np.ndarray]]) -> np.ndarray:
    """The nonlinear plant (6 states, ``mk_model.derivatives``) from ``z0`` through held torques ``(t_a, t_b, u)``."""
    c = mk_model.coefficients(robot)
    s = np.array(_six(z0, robot))
    for a, b, u in pieces:
        if b <= a:
            continue
        sol = solve_ivp(
            lambda _t, y, u=u: mk_model.derivatives(y, u[0], u[1], c),
            (a, b),
            s,
            method="DOP853",
            rtol=1e-13,
            atol=1e-15,
        )
        s = sol.y[:, -1]
    return np.array([*_five(s, robot), s[2] + s[3]])


@pytest.mark.parametrize("delay", [0.0, 0.0037])
def test_the_interval_map_against_the_nonlinear_flow(delay: float) -> None:
    """Φ_k, Γ_k^a, Γ_k^b by central differences of the nonlinear flow; d_k from the flow with the nominal torques held.

    In the six states (x, y, θ, η1, η2, σ = φ1 + φ2) of the odometry's linearisation (the first five are
    the true-state loop's ``Phi``, ``Gamma_a``, ``Gamma_b``, ``d``: checked to be the same).

    Differences with a step of 1e-5 of a flow integrated at rtol 1e-13: truncation ~ 1e-10·|f''|,
    integration error ~ 1e-13/1e-5 = 1e-8; 1e-6 bounds both (entries of Φ, Γ are 1e-3..1).  d_k: the
    flow from s*(t_k) with the held nominal torques minus s*(t_k+1) is d_k plus terms of second order in
    d_k (|d_k| ~ 1e-7: ~1e-14) and the nominal's own error (~1e-12); 1e-3 of |d_k| + 1e-11 covers them.
    """
    Ts = 0.01
    lin = linearise(Loop(Ts=Ts, delay=delay, trajectory="lissajous", plant=TILTED))
    nom = lin.nominal
    for k in (0, 1234, 4321):
        tk = float(lin.t[k])
        z0 = np.concatenate([nom.state(np.array([tk]))[:, 0], [np.sum(nom.wheels(np.array([tk]))[:, 0])]])
        u_prev, u_now = nom.torque(np.array([tk - Ts]))[:, 0], nom.torque(np.array([tk]))[:, 0]

        def flow(
            dz: np.ndarray, du_prev: np.ndarray, du: np.ndarray, tk: float = tk, z0: np.ndarray = z0
        ) -> np.ndarray:
            pieces = [(tk, tk + delay, u_prev + du_prev), (tk + delay, tk + Ts, u_now + du)]  # noqa: B023
            return _flow(TILTED, z0 + dz, pieces)

        h, zero2, zero6 = 1e-5, np.zeros(2), np.zeros(6)
        for j in range(6):
            e = np.zeros(6)
            e[j] = h
            fd = (flow(e, zero2, zero2) - flow(-e, zero2, zero2)) / (2 * h)
            np.testing.assert_allclose(lin.Phi6[k, :, j], fd, rtol=0, atol=1e-6)
        for j in range(2):
            e2 = np.zeros(2)
            e2[j] = h
            fd_b = (flow(zero6, zero2, e2) - flow(zero6, zero2, -e2)) / (2 * h)
            np.testing.assert_allclose(lin.Gamma_b6[k, :, j], fd_b, rtol=0, atol=1e-6)
            fd_a = (flow(zero6, e2, zero2) - flow(zero6, -e2, zero2)) / (2 * h)
            np.testing.assert_allclose(lin.Gamma_a6[k, :, j], fd_a, rtol=0, atol=1e-6)
        end = np.array([tk + Ts])
        held = flow(zero6, zero2, zero2) - np.concatenate([nom.state(end)[:, 0], [np.sum(nom.wheels(end)[:, 0])]])
        d = lin.d6[k]
        assert np.max(np.abs(d)) > 1e-9  # the Lissajous figure's torques change within the sample
        # σ is some 100 rad after two periods: its own integration error is rtol 1e-12 of that
        np.testing.assert_allclose(held, d, rtol=0, atol=1e-3 * np.max(np.abs(d)) + 1e-11 * max(1.0, abs(z0[5])))
    np.testing.assert_array_equal(lin.Phi6[:, :5, :5], lin.Phi)
    np.testing.assert_array_equal(lin.Gamma_b6[:, :5], lin.Gamma_b)
    np.testing.assert_array_equal(lin.Gamma_a6[:, :5], lin.Gamma_a)
    np.testing.assert_array_equal(lin.d6[:, :5], lin.d)


def _double_integrator(Ts: float, delay: float, K0: float, K1: float) -> np.ndarray:
    """One axis of ζ̈ = w with the PD law (10) held by a ZOH after a delay: the closed-form map of (p, v, w_prev)."""
    T, r = Ts, Ts - delay  # r: how long this sample's w acts
    Phi = np.array([[1.0, T], [0.0, 1.0]])
    Gb = np.array([r * r / 2.0, r])  # ∫ of this sample's w over [t_k + τ, t_k+1)
    Ga = np.array([(T * T - r * r) / 2.0, T - r])  # of the previous one's over [t_k, t_k + τ)
    K = np.array([K0, K1])
    F = np.zeros((3, 3))
    F[:2, :2] = Phi - np.outer(Gb, K)
    F[:2, 2] = Ga
    F[2, :2] = -K
    return F


def _at_rest(Ts: float) -> ReferenceSpec:
    return ReferenceSpec("rest", lambda _t: ((0.3, 0.2), (0.0, 0.0), (0.0, 0.0)), period=Ts, theta_rest=0.4)


@pytest.mark.parametrize(("Ts", "delay"), [(0.01, 0.0), (0.1, 0.03), (0.3, 0.0), (0.2, 0.2), (0.45, 0.0), (0.3, 0.2)])
def test_at_rest_without_friction_the_loop_is_the_double_integrator_exactly(Ts: float, delay: float) -> None:
    """At rest (a reference that stands still) with no hub friction the robot's sampled loop is two double integrators.

    Linearised at v = 0 the kinematics are x' = cos θ·δv, y' = sin θ·δv, θ' = δ(η2 − η1)/d, and without
    friction (k1 = 0) and Coriolis term (α = 0) η' = M⁻¹B·u: a held torque gives a constant ζ̈, and the law
    (8) makes it w = −K1 ξ − K0 ζ exactly.  So the monodromy (one sample) has the eigenvalues of the double
    integrator's closed form on each axis (3 with the delay's previous input), and the eigenvalue 1 of the
    heading: the robot may stand at any heading with ζ = ζ_d (a family of equilibria).  RK4 is exact for
    this polynomial motion: the eigenvalues agree to round-off, 1e-9 (the eigenvalues of a nilpotent-like
    block are sensitive: double roots at 0 for τ = 0 move by sqrt(eps) ~ 1e-8... see the tolerance below).
    The closed-form stability limits: without delay Ts < min(2·K1/K0, 2/K1) = 0.4 s (Jury), so 0.45 s is
    unstable; with a one-sample delay (τ = Ts) the cubic z³ − 2z² + (1 + K0T²/2 + K1T)z + K0T²/2 − K1T.
    """
    flat = ROBOT._replace(k1=0.0)
    loop = Loop(Ts=Ts, delay=delay, trajectory=_at_rest(Ts), plant=flat, u_max=1e9)
    F, _ = linearise(loop).closed_loop()
    robot_eig = np.linalg.eigvals(F[0])
    di = _double_integrator(Ts, delay, GAINS.K0_1, GAINS.K1_1)
    expected = np.concatenate([np.linalg.eigvals(di), np.linalg.eigvals(di), [1.0]])
    # match each expected eigenvalue to the nearest remaining one; double roots (0 at τ = 0, and the two
    # axes' identical pairs) are split by round-off ε·|F| to about sqrt(ε·|F|) ~ 1e-7 at most
    remaining = list(robot_eig)
    for lam in expected:
        i = int(np.argmin([abs(lam - r) for r in remaining]))
        assert abs(remaining.pop(i) - lam) < 1e-6, (lam, robot_eig)
    p = predict(loop)
    rho_di = float(np.max(np.abs(np.linalg.eigvals(di))))
    assert p.spectral_radius == pytest.approx(max(1.0, rho_di), rel=1e-6)
    if delay == Ts:  # the one-sample delay's closed-form characteristic polynomial
        K0, K1, T = GAINS.K0_1, GAINS.K1_1, Ts
        roots = np.roots([1.0, -2.0, 1 + K0 * T * T / 2 + K1 * T, K0 * T * T / 2 - K1 * T])
        assert max(abs(roots)) == pytest.approx(rho_di, rel=1e-9)
    if delay == 0.0:
        assert (rho_di < 1.0) == (Ts < min(2 * GAINS.K1_1 / GAINS.K0_1, 2 / GAINS.K1_1))


# -- against the co-simulation ----------------------------------------------------------------------


def _cosim(fmus: dict[str, Path], trajectory: str, Ts: float, delay: float, stop: float, window: tuple[float, float]):  # type: ignore[no-untyped-def]
    """``error_rms_window`` and the saturation of the real FMUs through the master, dt = 1 ms, true-state feedback."""
    config = RunConfig(
        dt=0.001,
        stop_time=stop,
        steps={"controller": Ts},
        parameters={"controller": {"trajectory": mk_model.TRAJECTORIES[trajectory], "delay": delay}},
    )
    result = run(config, fmus)
    assert result.ok
    return window_rms(result.simulation, config.values(), *window), result


@pytest.mark.parametrize(("Ts", "delay"), [(0.01, 0.0), (0.01, 0.004), (0.04, 0.0), (0.04, 0.01)])
def test_the_prediction_against_the_cosimulation_on_the_lissajous_figure(
    fmus: dict[str, Path], Ts: float, delay: float
) -> None:
    """Lissajous (13), true-state feedback, torques below the limit: the co-simulated RMS within the derived tolerance.

    The window 16..80 s is one whole period (64 s) after the start-up: the initial velocity error (0.2 m/s)
    decays as exp(-2.5 t), below 1e-16 m by 16 s, and the heading settles at a rate of at least 0.69/s.
    The neglected terms are of second order in the deviation δz: relative to the first-order ones they are
    of the size of the deviation against the scale on which the loop bends — 1 rad for the heading (the
    kinematics' cos θ, sin θ and the law's rotation), the nominal speed for the wheel speeds (the terms
    v·δθ, δv·δθ).  So the prediction holds to a relative ``rel = max|δθ| + max|δη|/min|v*|``, taken from
    the prediction itself; the co-simulation adds its plant's RK4 error at 1 ms (below 1e-12 m) and is
    compared with a tolerance of 3·rel (measured: agreement within 4e-7 where rel is about 1e-3).
    """
    window = (16.0, 80.0)
    pred = predict(Loop(Ts=Ts, delay=delay, trajectory="lissajous", dt=0.001, window=window))
    assert pred.stable
    assert not pred.saturates
    measured, result = _cosim(fmus, "lissajous", Ts, delay, 80.0, window)
    nom = nominal(REFERENCES["lissajous"], ROBOT, ROBOT, GAINS)
    z = nom.state(np.linspace(nom.t0, nom.t0 + nom.period, 6401))
    v_min = float(np.min(np.abs(z[3] + z[4])))
    dev = pred.deviation
    rel = float(np.max(np.abs(dev[:, 2])) + np.max(np.abs(dev[:, 3:])) / v_min)
    assert rel < 0.05  # the deviation is small: the linear theory applies
    assert measured == pytest.approx(pred.error_rms, rel=3 * rel + 1e-12 / pred.error_rms)
    # point by point, per axis, intersample included: the co-simulated ζ − ζ_d at every row of the window
    sim = result.simulation
    t = sim.column("time")
    rows = (t >= window[0]) & (t < window[1])
    zeta = true_control_point(sim, GAINS.e, GAINS.delta)[rows] - reference(t[rows], "lissajous")
    predicted = pred.error_at(t[rows])
    assert np.max(np.abs(zeta - predicted)) <= 3 * rel * np.max(np.abs(predicted)) + 1e-12
    # a window that is not a whole period: the prediction's rows at their phase in the period
    part = (30.0, 50.0)
    pred_part = predict(Loop(Ts=Ts, delay=delay, trajectory="lissajous", dt=0.001, window=part))
    assert abs(pred_part.error_rms / pred.error_rms - 1.0) > 0.01  # a window that differs from the whole period
    measured_part = window_rms(result.simulation, result.config.values(), *part)
    assert measured_part == pytest.approx(pred_part.error_rms, rel=3 * rel + 1e-12 / pred_part.error_rms)
    # the co-simulation saturated only in the start-up, before the window: the samples after 10 s are below u_max
    u = result.simulation.column("plant.u1"), result.simulation.column("plant.u2")
    late = result.simulation.column("time") >= 10.0
    assert max(np.max(np.abs(u[0][late])), np.max(np.abs(u[1][late]))) < 1.5


def test_on_the_circle_prediction_and_cosimulation_are_zero(fmus: dict[str, Path]) -> None:
    """Circle (12) at Ts = 10 ms: constant torques drive the robot round the circle by themselves.

    On the circle the nominal torque u*(t) is constant (steady speed and yaw rate), so holding it
    between samples changes nothing: the forcing d_k = ∫Φ·B·(u*(t_k) − u*(s)) ds is zero and the steady
    periodic response is the nominal motion itself, on the reference.  The prediction is zero to the
    nominal's accuracy (1e-12 relative: 1e-12 m); the co-simulation stays below 3e-10 m (the issue's
    measurement; its plant's RK4 and the start-up transient's remains), where the double integrator
    would predict 2.4e-4 m.
    """
    window = (16.0, 24.0)
    pred = predict(Loop(Ts=0.01, trajectory="circle", dt=0.001, window=window))
    assert pred.stable
    assert not pred.saturates
    assert pred.error_rms < 1e-12
    measured, _ = _cosim(fmus, "circle", 0.01, 0.0, 24.0, window)
    assert measured < 3e-10


def test_dac_noise_against_a_monte_carlo_of_the_linear_model() -> None:
    """The DAC's rounding as white noise (uniform over one LSB) on each applied torque, against a Monte-Carlo.

    The Monte-Carlo is the linearised loop written out from its definitions — the applied torque
    u_k + ν_k of sample k acts from t_k + τ and, as the previous torque, over the next interval's first τ;
    the rows between samples from the matrices to each output point — with ν_k drawn uniform on
    ±LSB/2, 400 paths over one period after a period of burn-in (the loop contracts by ~1e-42 per period).
    A 6-bit DAC (LSB = 0.048 N·m) makes the noise part dominate.  Tolerance: 5 standard errors of the
    Monte-Carlo's mean square (from the spread of its paths), a 1-in-1.7-million chance of failing.
    """
    Ts, delay, bits = 0.04, 0.01, 6
    loop = Loop(Ts=Ts, delay=delay, trajectory="lissajous", dac_bits=bits, window=(64.0, 128.0))
    pred = predict(loop)
    lin = linearise(loop)
    assert pred.error_rms_stochastic > 3 * pred.error_rms_deterministic
    lsb = 1.5 / (2 ** (bits - 1) - 1)
    rng = np.random.default_rng(11)
    paths, N = 400, lin.t.size
    dz = np.zeros((paths, 5))
    applied_prev = np.zeros((paths, 2))
    sums = np.zeros(paths)
    for rep in range(2):
        for k in range(N):
            applied = np.einsum("ij,pj->pi", lin.K[k], dz) + rng.uniform(-lsb / 2, lsb / 2, size=(paths, 2))
            if rep == 1:
                rows = (
                    np.einsum("jab,pb->pja", lin.out_Phi[k], dz)
                    + np.einsum("jab,pb->pja", lin.out_Gamma_a[k], applied_prev)
                    + np.einsum("jab,pb->pja", lin.out_Gamma_b[k], applied)
                    + lin.out_d[k]
                )
                zeta = np.einsum("jab,pjb->pja", lin.C[k], rows) + lin.offset[k]
                sums += np.sum(zeta**2, axis=(1, 2))
            dz = (
                np.einsum("ij,pj->pi", lin.Phi[k], dz)
                + np.einsum("ij,pj->pi", lin.Gamma_a[k], applied_prev)
                + np.einsum("ij,pj->pi", lin.Gamma_b[k], applied)
                + lin.d[k]
            )
            applied_prev = applied
    ms = sums / (N * lin.out_Phi.shape[1])  # each path's mean square over the period
    se = float(np.std(ms, ddof=1) / math.sqrt(paths))
    assert abs(float(np.mean(ms)) - pred.error_rms**2) < 5 * se


def _odometry_monte_carlo(  # type: ignore[no-untyped-def]
    Ts: float,
    counts: int,
    paths: int,
    h: float,
    stop: float,
    window: tuple[float, float],
    start: float = 0.0,
    rate_window: int = 0,
    rate_errors: bool = False,
):
    """The nonlinear sampled loop with odometry feedback, vectorised over paths; white encoder noise.

    Written here from the documented behaviour (README, ``mk_sensors``): the plant (3)–(4) by RK4 with
    steps ``h`` (torques held, clipped at 1.5 N·m), starting at rest at the origin; at each sample the
    wheel angles plus noise uniform on ±q/2 (none at t = 0, where the wheels read 0 exactly), the heading
    from the encoders, the position by the midpoint rule, the wheel rates by the backward difference
    (0 at the first sample), the law (8)–(10) in float64.  Path 0 has no noise.  Returns each path's
    mean square of |ζ − ζ_d| over the window's grid points (spacing ``h``).  ``start`` > 0: the loop
    starts at that time on the nominal motion instead (the odometry on its pose), and the times of
    ``stop`` and ``window`` count from there.  ``rate_window`` W > 0: the wheel rates are the slope of
    the least-squares line through the last W readings (fewer at the start, as the controller does; from
    the nominal's readings before ``start`` when starting on it).  ``rate_errors``: also each path's mean
    square over the samples in the window of η̂_i − η_i per wheel (paths, 2) and of max_i |η̂_i − η_i| (paths,).
    """
    from fmu_src.mk_law import law_constants

    robot = ROBOT
    c = mk_model.coefficients(robot)
    k = law_constants(_law(robot))
    R, d = robot.R, robot.d
    q = 2 * math.pi / counts
    rng = np.random.default_rng(21)
    s = np.zeros((6, paths))  # x, y, φ1, φ2, η1, η2
    pose = np.zeros((3, paths))
    if start > 0.0:
        nom = nominal(REFERENCES["lissajous"], ROBOT, ROBOT, GAINS)
        z0, w0 = nom.state(np.array([start]))[:, 0], nom.wheels(np.array([start]))[:, 0]
        s[:] = np.array([z0[0], z0[1], w0[0], w0[1], z0[3], z0[4]])[:, None]
        pose[:] = z0[:3, None]

    def f(s: np.ndarray, u: np.ndarray) -> np.ndarray:
        theta = R / (2 * d) * (s[3] - s[2])
        v, deta = s[4] + s[5], s[5] - s[4]
        r1 = c.g_b * u[0] - (-c.c_n * s[5] * deta + c.f_n * s[4])
        r2 = c.g_b * u[1] - (c.c_n * s[4] * deta + c.f_n * s[5])
        return np.array(
            [v * np.cos(theta), v * np.sin(theta), 2 / R * s[4], 2 / R * s[5], (c.a * r1 - c.b * r2) / c.det,
             (c.a * r2 - c.b * r1) / c.det]
        )  # fmt: skip

    n_sub = round(Ts / h)
    sums, count = np.zeros(paths), 0
    rate_sums, rate_max, rate_count = np.zeros((2, paths)), np.zeros(paths), 0
    phi_prev = phi0 = np.zeros((2, paths))
    theta0 = float(pose[2, 0])
    for kk in range(round(stop / Ts)):
        t = start + kk * Ts
        noise = np.zeros((2, paths))
        if kk > 0:  # antithetic pairs: paths 1..m and m+1..2m see opposite noise
            m = (paths - 1) // 2
            draw = rng.uniform(-q / 2, q / 2, size=(2, m))
            noise[:, 1 : m + 1], noise[:, m + 1 : 2 * m + 1] = draw, -draw
        phi = s[2:4] + noise
        if kk == 0:
            phi0, rates = phi, np.zeros((2, paths))
            history = [phi]
            if start > 0.0:  # as the prediction: the rates from the nominal's samples before
                before = max(rate_window, 2) - 1
                history = [nom.wheels(np.array([start - m * Ts]))[:, :1] + 0 * phi for m in range(before, 0, -1)]
                history.append(phi)
                rates = (phi - history[-2]) / Ts
        else:
            ds = R / 2 * ((phi[0] - phi_prev[0]) + (phi[1] - phi_prev[1]))
            theta = theta0 + R / (2 * d) * ((phi[1] - phi0[1]) - (phi[0] - phi0[0]))
            mid = 0.5 * (pose[2] + theta)
            pose = np.array([pose[0] + ds * np.cos(mid), pose[1] + ds * np.sin(mid), theta])
            history.append(phi)
            rates = (phi - phi_prev) / Ts
        if rate_window:
            history = history[-rate_window:]
            if len(history) >= 2:
                tt = np.arange(len(history)) * Ts
                tt = tt - tt.mean()
                ang = np.array(history)
                rates = np.einsum("i,i...->...", tt, ang - ang.mean(axis=0)) / np.sum(tt**2)
        phi_prev = phi
        zd, xd, ad = mk_model.lissajous(t)
        ref = tuple(np.full(paths, v) for v in (*zd, *xd, *ad))
        zhat = np.array([pose[0], pose[1], pose[2], R / 2 * rates[0], R / 2 * rates[1]])
        if window[0] <= t - start < window[1]:
            rate_err = zhat[3:] - s[4:6]
            rate_sums += rate_err**2
            rate_max += np.max(rate_err**2, axis=0)
            rate_count += 1
        u = np.clip(law_torques(k, zhat, ref)[0], -1.5, 1.5)
        for j in range(n_sub):
            tj = t + j * h
            if window[0] <= tj - start < window[1]:
                theta = R / (2 * d) * (s[3] - s[2])
                zeta = s[0] + GAINS.e * np.cos(theta + GAINS.delta), s[1] + GAINS.e * np.sin(theta + GAINS.delta)
                zdj = mk_model.lissajous(tj)[0]
                sums += (zeta[0] - zdj[0]) ** 2 + (zeta[1] - zdj[1]) ** 2
                count += 1
            k1 = f(s, u)
            k2 = f(s + 0.5 * h * k1, u)
            k3 = f(s + 0.5 * h * k2, u)
            k4 = f(s + h * k3, u)
            s = s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    if rate_errors:
        return sums / count, (rate_sums / rate_count).T, rate_max / rate_count
    return sums / count


@pytest.mark.parametrize(("estimator", "rate_window"), [("backward", 0), ("least_squares", 4), ("least_squares", 8)])
def test_odometry_with_ideal_encoders_against_the_nonlinear_loop_on_the_nominal(
    estimator: str, rate_window: int
) -> None:
    """The deterministic part with odometry feedback (its lag and midpoint-rule drift) against the nonlinear loop.

    Both start on the nominal motion at the start of its second period, the odometry on the true pose, so
    they differ by the terms of second order in the deviation (the deviation is some 1e-4 m, 1e-3 rad and
    1e-3 m/s against the scales of 1 m, 1 rad and the nominal speed 0.06..0.2 m/s: ~1e-2 at most) and the
    plant's RK4 at 5 ms (1e-10 m): 2 %.  Also measured against the co-simulation, which starts at rest:
    0.6 % apart at Ts = 10 ms, 5.6 % at 40 ms (the start-up's turn adds to the odometry's drift, which
    nothing corrects).  Measured here: within 1e-4 for the backward difference and least squares over
    4 and 8 samples.
    """
    for Ts in (0.01, 0.04):
        loop = Loop(
            Ts=Ts,
            trajectory="lissajous",
            dt=0.005,
            window=(16.0, 80.0),
            feedback="odometry",
            velocity_estimator=estimator,
            velocity_window=max(rate_window, 2),
        )
        ms = _odometry_monte_carlo(Ts, 4096, 1, 0.005, 80.0, (16.0, 80.0), start=64.0, rate_window=rate_window)
        assert math.sqrt(ms[0]) == pytest.approx(predict(loop).error_rms_deterministic, rel=0.02)


@pytest.mark.parametrize(("estimator", "rate_window"), [("backward", 0), ("least_squares", 4)])
def test_odometry_with_white_encoder_noise_against_a_nonlinear_monte_carlo(estimator: str, rate_window: int) -> None:
    """Odometry feedback, Lissajous, Ts = 10 ms, white encoder noise of 16384 counts: the prediction against 201 paths.

    Deterministic part (path 0, no noise): the prediction's linearised estimator against the nonlinear
    loop started at rest; their odometry drifts differ by what the start-up (about 2 s of 80 s) adds to
    the midpoint rule's drift, a few per cent of it: 5 % (measured 0.6 %, also against the co-simulation).
    Stochastic part: the odometry's heading noise integrates into a random walk of the position, so each
    path's mean square varies a lot.  Antithetic pairs (noise n and −n) cancel the part of first order in
    the noise: half their sum minus path 0 is the noise's own mean square, whose mean over 100 pairs is
    compared with the predicted one within 4 standard errors (from the pairs' spread).  At 16384 counts the
    loop is linear in the noise (measured: ratio 0.99 ± 0.07, and 0.97 at 2^18 counts; at 4096 counts the
    nonlinear loop has 1.34 times the predicted noise variance, at 1024 about 7).
    """
    Ts, counts, h, window = 0.01, 16384, 0.005, (16.0, 80.0)
    loop = Loop(
        Ts=Ts,
        trajectory="lissajous",
        dt=h,
        window=window,
        feedback="odometry",
        encoder_counts=counts,
        velocity_estimator=estimator,
        velocity_window=max(rate_window, 2),
    )
    pred = predict(loop)
    ms, rate_ms, rate_max = _odometry_monte_carlo(
        Ts, counts, 201, h, 80.0, window, rate_window=rate_window, rate_errors=True
    )
    assert math.sqrt(ms[0]) == pytest.approx(pred.error_rms_deterministic, rel=0.05)
    pairs = 0.5 * (ms[1:101] + ms[101:201]) - ms[0]
    se = float(np.std(pairs, ddof=1) / math.sqrt(pairs.size))
    assert se < 0.2 * pred.error_rms_stochastic**2  # the Monte-Carlo resolves the noise part
    assert abs(float(np.mean(pairs)) - pred.error_rms_stochastic**2) < 4 * se
    # the wheel-rate estimate's error at the samples (noise dominated: 2.5e-3 m/s against 9e-5 of lag):
    # per wheel, its mean square is exact in the linear model: within 4 standard errors of the pairs' mean
    for i in range(2):
        wheel = 0.5 * (rate_ms[1:101, i] + rate_ms[101:201, i])
        se_w = float(np.std(wheel, ddof=1) / math.sqrt(wheel.size))
        assert abs(float(np.mean(wheel)) - pred.rate_error_rms_wheels[i] ** 2) < 4 * se_w
    # the larger of the two, as the controller's velocity_error takes it: the prediction takes the noise as
    # Gaussian, the backward difference's is a sum of two uniform roundings per wheel, whose E[max(a², b²)]
    # is 1.600 variances against the Gaussian's 1 + 2/π = 1.637 (2.3 % more): within that and 4 standard errors
    largest = 0.5 * (rate_max[1:101] + rate_max[101:201])
    se_m = float(np.std(largest, ddof=1) / math.sqrt(largest.size))
    gap = 0.023 * pred.rate_error_rms**2
    assert abs(float(np.mean(largest)) - pred.rate_error_rms**2) < gap + 4 * se_m


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"Ts": 0.03}, "0.03 s must divide 64.0 s"),
        ({"Ts": 0.01, "delay": 0.02}, "delay = 0.02 s is not allowed"),
        ({"Ts": 0.01, "window": (100.0, 200.0)}, "periodic on [0, 192.0) s"),
        ({"Ts": 0.01, "trajectory": "square"}, "trajectory = 'square' is not allowed"),
        ({"Ts": 0.01, "feedback": "gps"}, "feedback = 'gps' is not allowed"),
        ({"Ts": 0.01, "encoder_counts": 1024}, "encoder_counts needs feedback = odometry"),
        ({"Ts": 0.01, "dac_bits": 1}, "dac_bits = 1 is not allowed"),
        ({"Ts": -0.01}, "Ts = -0.01 is not allowed"),
    ],
)
def test_a_configuration_the_model_cannot_predict_is_one_line(changes: dict[str, object], message: str) -> None:
    """What the prediction cannot do is a ValueError of one line naming the value, before any work."""
    with pytest.raises(ValueError, match=re.escape(message)) as err:
        predict(Loop(**changes))  # type: ignore[arg-type]
    assert "\n" not in str(err.value)


def test_at_256_counts_and_fast_sampling_the_prediction_says_it_does_not_hold(fmus: dict[str, Path]) -> None:
    """256 counts/rev at Ts = 2 ms: the backward difference turns one count into R/2·q/Ts = 0.16 m/s of rate noise.

    The linear loop's torque noise is then far beyond the 1.5 N·m limit, so the prediction says it
    saturates (it does not hold); the co-simulation indeed clips a large share of its samples.  At
    4096 counts and 10 ms the same loop stays well inside the limit (mean + 3 sigma < 1.5 N·m).
    """
    window = (16.0, 32.0)
    pred = predict(Loop(Ts=0.002, trajectory="lissajous", feedback="odometry", encoder_counts=256, window=window))
    assert pred.saturates
    assert pred.torque_sigma > 1.5
    calm = predict(Loop(Ts=0.01, trajectory="lissajous", feedback="odometry", encoder_counts=4096, window=window))
    assert not calm.saturates
    config = RunConfig(
        dt=0.001,
        stop_time=32.0,
        steps={"controller": 0.002},
        parameters={"controller": {"trajectory": 2, "feedback": 1, "encoder_counts": 256}},
    )
    result = run(config, fmus)
    assert result.metrics["saturation_fraction"] > 0.1


@pytest.mark.parametrize(
    ("Ts", "counts", "estimator"), [(0.01, 2**22, "backward"), (0.04, 0, "backward"), (0.01, 0, "least_squares")]
)
def test_the_wheel_rate_estimate_error_against_the_cosimulation(
    fmus: dict[str, Path], Ts: float, counts: int, estimator: str
) -> None:
    """Odometry feedback, fine or ideal encoders: the RMS of max_i |η̂_i − η_i| at the samples over 16..80 s.

    The co-simulation's is the controller's output ``velocity_error`` (the latest sample's, held) on the
    window's rows.  The rate estimate's error is its lag behind the true rate (about (W−1)/2 samples of
    the wheels' acceleration), linear in the deviation; the neglected terms are of second order, relative
    ~1e-2 at most (as for the odometry's deterministic part above): 1e-2.  At 2^22 counts the rounding adds
    a noise of ~3e-6 m/s against a lag of 9e-5 (its share of the mean square, 0.1 %, is in the prediction).
    Measured: within 8e-6 (2^22 counts, 10 ms), 5e-7 (40 ms) and 2e-7 (least squares over 4 samples).  The
    run's metric ``velocity_estimate_error_rms`` is over all rows from t = 0, start-up included: it is not
    the window's (here 3 times it), and says so by differing.
    """
    window = (16.0, 80.0)
    loop = Loop(
        Ts=Ts,
        trajectory="lissajous",
        dt=0.001,
        window=window,
        feedback="odometry",
        encoder_counts=counts,
        velocity_estimator=estimator,
    )
    pred = predict(loop)
    assert pred.rate_error_rms > 0.0
    a, b = pred.rate_error_rms_wheels
    assert max(a, b) <= pred.rate_error_rms <= math.hypot(a, b)  # the largest of two lies between
    config = RunConfig(
        dt=0.001,
        stop_time=80.0,
        steps={"controller": Ts},
        parameters={
            "controller": {
                "trajectory": mk_model.TRAJECTORIES["lissajous"],
                "feedback": 1,
                "encoder_counts": counts,
                "velocity_estimator": 0 if estimator == "backward" else 1,
            }
        },
    )
    result = run(config, fmus)
    assert result.ok
    sim = result.simulation
    t = sim.column("time")
    rows = (t >= window[0]) & (t < window[1])
    measured = float(np.sqrt(np.mean(sim.column("controller.velocity_error")[rows] ** 2)))
    assert measured == pytest.approx(pred.rate_error_rms, rel=1e-2)
    assert result.metrics["velocity_estimate_error_rms"] > 2 * measured
