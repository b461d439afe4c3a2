"""The linear sampled-data engine (cosim.predict.linear) against independent references.

* Van Loan's integrals against ``scipy.integrate.quad_vec`` of the same integrands, and the sampled
  double integrator against its closed forms.
* The stationary prediction against a brute-force Monte-Carlo simulation of the same loop, written
  here from the double integrator's closed-form substeps (no matrix exponential, no Lyapunov
  equation): periodic, with a delay (within and beyond one period), with a jittered delay, with a
  jittered sampling instant; noise and a deterministic forcing, apart and together.
* The stability limits in Ts of the double integrator under the sampled PD law, with and without a
  one-sample delay, from the Jury criterion, against the engine's spectral radius crossing 1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest
import scipy.integrate
import scipy.linalg

from cosim.errors import ConfigError
from cosim.predict import (
    Controller,
    Forcing,
    Plant,
    Timing,
    TimingMode,
    double_integrator,
    double_integrator_loop,
    double_integrator_tracking,
    linear,
    pd_controller,
    predict,
    sample_piece,
    van_loan,
)

# --- Van Loan and exact sampling -------------------------------------------------------------------


def _test_system() -> tuple[np.ndarray, np.ndarray]:
    """A held system ξ = [x (3); u (1)] with a lightly damped mode and a full noise covariance."""
    A = np.array([[0.0, 1.0, 0.0], [-4.0, -0.3, 1.0], [0.5, 0.0, -2.0]])
    B = np.array([[0.0], [1.0], [0.5]])
    F = np.zeros((4, 4))
    F[:3, :3], F[:3, 3:] = A, B
    G = np.array([[1.0, 0.2, 0.0, 0.0], [0.3, 1.0, 0.1, 0.0], [0.0, 0.4, 0.7, 0.0], [0.0, 0.0, 0.0, 0.0]])
    return F, G @ G.T


@pytest.mark.parametrize("T", [1e-3, 0.05, 0.7])
def test_van_loan_integrals_equal_quadrature_of_the_integrands(T: float) -> None:
    F, R = _test_system()

    def W_of(t: float) -> np.ndarray:
        return scipy.linalg.expm(F * t) @ R @ scipy.linalg.expm(F * t).T

    Phi, W, WW = van_loan(F, R, T)
    # quad_vec to epsrel 1e-12 on smooth integrands: its error is far below the 1e-9 compared with;
    # the block exponential is accurate to a few ulps of its norm (Higham's scaling and squaring)
    W_ref, _ = scipy.integrate.quad_vec(W_of, 0.0, T, epsabs=1e-15, epsrel=1e-12)
    WW_ref, _ = scipy.integrate.quad_vec(lambda s: (T - s) * W_of(s), 0.0, T, epsabs=1e-15, epsrel=1e-12)
    np.testing.assert_allclose(Phi, scipy.linalg.expm(F * T), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(W, W_ref, rtol=1e-9, atol=1e-9 * np.max(np.abs(W_ref)))
    np.testing.assert_allclose(WW, WW_ref, rtol=1e-9, atol=1e-9 * np.max(np.abs(WW_ref)))


@pytest.mark.parametrize("T", [1e-3, 0.05, 0.7])
def test_the_moment_integral_equals_quadrature(T: float) -> None:
    F, R = _test_system()
    M = R + np.diag([0.5, 0.1, 0.2, 1.0])  # any symmetric matrix: a start moment with the input's variance
    ref, _ = scipy.integrate.quad_vec(
        lambda t: scipy.linalg.expm(F * t) @ M @ scipy.linalg.expm(F * t).T, 0.0, T, epsabs=1e-15, epsrel=1e-12
    )
    np.testing.assert_allclose(linear._moment_integral(F, M, T), ref, rtol=1e-9, atol=1e-9 * np.max(np.abs(ref)))


@pytest.mark.parametrize("h", [1e-3, 0.01, 0.4])
def test_the_sampled_double_integrator_is_its_closed_form(h: float) -> None:
    q = 2.5  # acceleration noise density [m²/s³]
    piece = sample_piece(double_integrator(accel_noise=q), h)
    # ZOH: Φ = [[1, h], [0, 1]], Γ = [h²/2, h]; noise ∫ [s, 1]'[s, 1] q ds = q [[h³/3, h²/2], [h²/2, h]];
    # its integral over [0, h]: q [[h⁴/12, h³/6], [h³/6, h²/2]]. Tolerance: round-off of expm (1e-12).
    np.testing.assert_allclose(piece.Phi, [[1.0, h, h * h / 2], [0.0, 1.0, h], [0.0, 0.0, 1.0]], rtol=1e-12, atol=1e-15)
    W = q * np.array([[h**3 / 3, h**2 / 2], [h**2 / 2, h]])
    WW = q * np.array([[h**4 / 12, h**3 / 6], [h**3 / 6, h**2 / 2]])
    np.testing.assert_allclose(piece.W[:2, :2], W, rtol=1e-10)
    np.testing.assert_allclose(piece.WW[:2, :2], WW, rtol=1e-10)
    assert not np.any(piece.W[2:])
    assert not np.any(piece.W[:, 2:])


# --- stability limits from the Jury criterion ------------------------------------------------------


def no_delay_limit(K0: float, K1: float) -> float:
    """The largest stable Ts of ``ë = w`` (ZOH) under ``w_k = -K1 ė_k - K0 e_k``, no delay.

    Closed loop ``Φ - Γ K`` with ``Φ = [[1, h], [0, 1]]``, ``Γ = [h²/2, h]``, ``K = [K0, K1]``:
    ``P(z) = z² + a1 z + a0`` with ``a1 = K0 h²/2 + K1 h - 2`` (minus the trace) and
    ``a0 = 1 - K1 h + K0 h²/2`` (the determinant).  Jury, for a monic quadratic:
    ``P(1) = K0 h² > 0`` (always), ``P(-1) = 4 - 2 K1 h > 0`` (``h < 2/K1``), and ``|a0| < 1``:
    ``a0 < 1`` iff ``h < 2 K1/K0``; ``a0 > -1`` fails only between the roots
    ``(K1 ± √(K1² - 4K0))/K0`` when ``K1² > 4K0``, and the smaller root exceeds ``2/K1`` (squaring
    ``K1² - 2K0 > K1 √(K1² - 4K0)`` leaves ``4K0² > 0``), so it never binds first.  Hence
    ``Ts* = min(2/K1, 2K1/K0)``.
    """
    return min(2.0 / K1, 2.0 * K1 / K0)


def _jury_delayed(K0: float, K1: float, h: float) -> bool:
    """Jury's conditions for the loop with one sample of delay (see :func:`one_sample_delay_limit`)."""
    alpha, beta = K0 * h * h / 2.0, K1 * h
    a2, a1, a0 = -2.0, 1.0 + alpha + beta, alpha - beta
    p1 = 1.0 + a2 + a1 + a0
    pm1 = -1.0 + a2 - a1 + a0
    return p1 > 0.0 and pm1 < 0.0 and abs(a0) < 1.0 and 1.0 - a0 * a0 > abs(a1 - a0 * a2)


def one_sample_delay_limit(K0: float, K1: float) -> float:
    """The largest stable Ts when ``w_k`` acts one sample late (over ``[t_{k+1}, t_{k+2})``).

    State ``[e, ė, w_{k-1}]``: ``x_{k+1} = Φ x_k + Γ w_{k-1}``, ``w_k = -K x_k``.  Then
    ``P(z) = z (z - 1)² + K adj(zI - Φ) Γ = z³ - 2z² + (1 + α + β) z + (α - β)`` with
    ``α = K0 h²/2``, ``β = K1 h``.  Jury, for a monic cubic ``z³ + a2 z² + a1 z + a0``:
    ``P(1) = 2α > 0`` and ``P(-1) = -4 - 2β < 0`` always hold; ``|a0| < 1`` and
    ``1 - a0² > |a1 - a0 a2| = |1 + 3α - β|`` remain.  Their boundaries are polynomials in ``h``:
    ``α - β = ±1``; ``(α - β)² + 3α - β = 0`` (a complex pair on the unit circle), i.e.
    ``h (K0 h/2 - K1)² + 3K0 h/2 - K1 = 0``; and ``2 + 3α - β - (α - β)² = 0`` (a root at -1).
    The limit is the smallest positive root of these where the conditions switch from holding to
    failing.
    """
    polys = [
        np.array([K0 / 2, -K1, -1.0]),  # α - β - 1
        np.array([K0 / 2, -K1, 1.0]),  # α - β + 1
        np.polyadd(np.polymul([1.0, 0.0], np.polymul([K0 / 2, -K1], [K0 / 2, -K1])), [3 * K0 / 2, -K1]),
        np.polyadd(-np.polymul([K0 / 2, -K1, 0.0], [K0 / 2, -K1, 0.0]), [3 * K0 / 2, -K1, 2.0]),
    ]
    roots = sorted(
        r.real for poly in polys for r in np.roots(poly) if abs(r.imag) < 1e-12 * max(1.0, abs(r)) and r.real > 0
    )
    assert _jury_delayed(K0, K1, roots[0] * 1e-3), "stable at small Ts"
    for r in roots:
        if _jury_delayed(K0, K1, r * (1 - 1e-7)) and not _jury_delayed(K0, K1, r * (1 + 1e-7)):
            return float(r)
    raise AssertionError("no stability limit found")


def _bisect_radius(K0: float, K1: float, tau_samples: int, lo: float, hi: float) -> float:
    """The Ts where the engine's spectral radius crosses 1, by bisection to 1e-12 s."""

    def radius(h: float) -> float:
        plant, controller, timing = double_integrator_loop(K0, K1, h, tau=tau_samples * h)
        return predict(plant, controller, timing).spectral_radius

    assert radius(lo) < 1.0 < radius(hi)
    while hi - lo > 1e-12:
        mid = (lo + hi) / 2.0
        lo, hi = (mid, hi) if radius(mid) < 1.0 else (lo, mid)
    return (lo + hi) / 2.0


# near the limit the stationary covariance is ill-conditioned by nature (ρ → 1): scipy warns, the radius is exact
@pytest.mark.filterwarnings("ignore::scipy.linalg.LinAlgWarning")
@pytest.mark.parametrize(
    ("K0", "K1"),
    [
        (10.0, 5.0),  # the paper's gains: P(-1) binds, Ts* = 2/K1 = 0.4 s
        (10.0, 2.0),  # |a0| < 1 binds: Ts* = 2K1/K0 = 0.4 s
        (1.0, 2.2),  # K1² > 4K0 (real poles): still 2/K1
    ],
)
def test_the_stability_limit_without_delay_is_the_jury_closed_form(K0: float, K1: float) -> None:
    limit = no_delay_limit(K0, K1)
    found = _bisect_radius(K0, K1, 0, 0.5 * limit, 1.5 * limit)
    assert found == pytest.approx(limit, abs=1e-9)  # the brief's 1e-9 s; bisection runs to 1e-12 s


@pytest.mark.filterwarnings("ignore::scipy.linalg.LinAlgWarning")
@pytest.mark.parametrize(("K0", "K1"), [(10.0, 5.0), (10.0, 2.0), (1.0, 2.2), (100.0, 20.0)])
def test_the_stability_limit_with_one_sample_of_delay_is_the_jury_closed_form(K0: float, K1: float) -> None:
    limit = one_sample_delay_limit(K0, K1)
    assert limit < no_delay_limit(K0, K1)  # the delay shrinks the stable range
    found = _bisect_radius(K0, K1, 1, 0.5 * limit, 1.5 * limit)
    assert found == pytest.approx(limit, abs=1e-9)


def test_the_spectral_radius_of_one_mode_is_the_square_of_the_closed_loops() -> None:
    plant, controller, timing = double_integrator_loop(10.0, 5.0, 0.1)
    h, K0, K1 = 0.1, 10.0, 5.0
    closed = np.array([[1 - K0 * h * h / 2, h - K1 * h * h / 2], [-K0 * h, 1 - K1 * h]])
    rho = max(abs(np.linalg.eigvals(closed)))
    assert predict(plant, controller, timing).spectral_radius == pytest.approx(rho**2, rel=1e-12)


def test_jitter_that_moves_the_loop_past_its_limit_is_reported_unstable() -> None:
    # one sample of delay at Ts = 0.2 s is past its limit (about 0.15 s for the paper's gains), no delay is
    # not: a delay of 0 or Ts with probability 1/2 each is unstable in the mean square (and in the mean:
    # the second-moment operator's radius is at least the mean map's squared)
    limit = one_sample_delay_limit(10.0, 5.0)
    h = 0.2
    assert limit < h < no_delay_limit(10.0, 5.0)
    plant, controller, timing = double_integrator_loop(10.0, 5.0, h, tau=[0.0, h], probabilities=[0.5, 0.5])
    result = predict(plant, controller, timing)
    assert not result.stable
    assert result.spectral_radius > 1.0
    assert math.isnan(result.rms([1.0, 0.0]).total)


# --- against a brute-force Monte-Carlo simulation -------------------------------------------------


@dataclass(frozen=True)
class Case:
    """A loop: gains, period, timing as substep indices, the noises and the forcing."""

    name: str
    h: float = 0.1
    modes: tuple[tuple[float, int, int], ...] = ((1.0, 0, 0),)  # (probability, sample, actuation) in substeps
    whole: int = 0  # whole samples of delay
    accel_noise: float = 0.4  # [m²/s³]
    position_noise: float = 1e-4  # [m²]
    rate_noise: float = 4e-4  # [m²/s²]
    w_noise: float = 0.01  # [m²/s⁴]
    # (f0 [m/s²], f1 [m/s³]) per period, a cycle of 3: its e² about that of the noise, so that "both" tests
    # that the two parts' moments add (no cross term)
    forcing: tuple[tuple[float, float], ...] = ((10.0, 60.0), (-15.0, 0.0), (3.0, -30.0))
    # a loop periodic in samples: the gains (K0 [1/s²], K1 [1/s]) and the acceleration noise per period
    gains: tuple[tuple[float, float], ...] = ((10.0, 5.0),)
    accel_cycle: tuple[float, ...] = ()


M = 10  # substeps per period in the Monte-Carlo simulation (the timing's offsets are on this grid)

CASES = [
    Case("periodic"),
    Case("delay 0.4 Ts", modes=((1.0, 0, 4),)),
    Case("delay 1.3 Ts", modes=((1.0, 0, 3),), whole=1),
    Case("jittered delay 0, 0.5, 1 Ts", modes=((0.3, 0, 0), (0.5, 0, 5), (0.2, 0, 10))),
    Case("jittered sampling, 0.2 Ts of delay", modes=((0.6, 0, 2), (0.4, 3, 5))),
    Case("sampling at 0.2 Ts, jittered delay 0.9 or 1.5 Ts", modes=((0.5, 2, 1), (0.5, 2, 7)), whole=1),
    Case(
        "time-varying gains and noise, jittered delay",
        modes=((0.5, 0, 2), (0.5, 0, 6)),
        gains=((10.0, 5.0), (25.0, 3.0), (4.0, 8.0)),
        accel_cycle=(0.4, 0.0, 1.2),
    ),
]


def _engine(case: Case) -> linear.Prediction:
    """The engine's prediction of ``case``: the forcing ``ë = w + f0 + f1 (t - kh)``, ``r = [f0, f1]``."""
    plants = [
        double_integrator(
            accel_noise=q,
            weight_w=0.0,
            forcing=[1.0, 0.0],
            forcing_dynamics=[[0.0, 1.0], [0.0, 0.0]],  # ṙ0 = r1: r0 = f0 + f1 (t - kh)
        )
        for q in (case.accel_cycle or (case.accel_noise,))
    ]
    controllers = [pd_controller(K0, K1, case.position_noise, case.rate_noise, case.w_noise) for K0, K1 in case.gains]
    modes = tuple(TimingMode(p, s * case.h / M, a * case.h / M) for p, s, a in case.modes)
    timing = Timing(case.h, modes, case.whole)
    return predict(plants, controllers, timing, Forcing(np.array(case.forcing)))


def _monte_carlo(case: Case, chains: int, periods: int, burn: int, seed: int) -> dict[str, np.ndarray]:
    """Per chain, the time averages of e² and w² over ``periods`` after ``burn``: noise only, forcing only, both;
    and the average of e² at the periods' starts (both).

    Each substep of ``dt = h/M`` is the double integrator's exact solution with the input ``w`` and
    the forcing ``f0 + f1 (t - kh)`` (its values, the gains and the noise of period ``k``: entry ``k`` mod
    their cycle's length): ``Δė = (w + f) dt + f1 dt²/2``, ``Δe = ė dt + (w + f) dt²/2 +
    f1 dt³/6`` (``f`` at the substep's start), plus the exact noise increment, a Gaussian of
    covariance ``q [[dt³/3, dt²/2], [dt²/2, dt]]``.  At the sampling substep the controller reads
    ``e + v1``, ``ė + v2`` and computes ``w = -K0 (e + v1) - K1 (ė + v2) + d``; that ``w`` acts from
    its actuation substep (``whole`` periods later) on.  The time average of ``e²`` is the
    trapezoidal rule on the substep grid; ``w`` is constant on each substep, so ``w²`` is exact.
    """
    rng = np.random.default_rng(seed)
    h, dt = case.h, case.h / M
    probs = np.array([p for p, _, _ in case.modes])
    s_idx = np.array([s for _, s, _ in case.modes])
    a_idx = np.array([a for _, _, a in case.modes])
    unit = np.linalg.cholesky(np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]]))
    noise_cycle = case.accel_cycle or (case.accel_noise,)
    forcing = np.array(case.forcing)
    total = burn + periods
    draws = rng.choice(len(probs), size=(chains, total), p=probs)
    act_at = (np.arange(total) + case.whole) * M + a_idx[draws]  # substep at which w_k starts acting
    keys = ("noise", "forcing", "both")
    e = {key: np.zeros(chains) for key in keys}
    ed = {key: np.zeros(chains) for key in keys}
    w_hist = {key: np.zeros((chains, total)) for key in keys}
    acting = {key: np.zeros(chains) for key in keys}
    ptr = np.full(chains, -1)  # the latest w_k acting
    sum_e2 = {key: np.zeros(chains) for key in keys}
    sum_w2 = {key: np.zeros(chains) for key in keys}
    rows = np.arange(chains)
    starts = np.zeros(chains)  # e² at the periods' starts, noise and forcing
    for j in range(total * M):
        k, o = divmod(j, M)
        if o == 0:
            v = rng.standard_normal((chains, 3)) * np.sqrt([case.position_noise, case.rate_noise, case.w_noise])
        sampling = s_idx[draws[:, k]] == o
        for key in keys:
            noisy = key != "forcing"
            meas_e = e[key] + (v[:, 0] if noisy else 0.0)
            meas_ed = ed[key] + (v[:, 1] if noisy else 0.0)
            K0, K1 = case.gains[k % len(case.gains)]
            w_new = -K0 * meas_e - K1 * meas_ed + (v[:, 2] if noisy else 0.0)
            w_hist[key][sampling, k] = w_new[sampling]
        for _ in range(2):  # at most two actuations fall on one instant (actuation offsets 0 and h)
            nxt = np.minimum(ptr + 1, total - 1)
            due = (ptr + 1 < total) & (act_at[rows, nxt] <= j)
            ptr = np.where(due, ptr + 1, ptr)
        if k >= burn and o == 0:
            starts += e["both"] ** 2
        if k >= burn:
            for key in keys:
                acting[key] = np.where(ptr >= 0, w_hist[key][rows, np.maximum(ptr, 0)], 0.0)
                sum_w2[key] += acting[key] ** 2 * dt
                sum_e2[key] += e[key] ** 2 * (dt / 2 if j == burn * M else dt)
        else:
            for key in keys:
                acting[key] = np.where(ptr >= 0, w_hist[key][rows, np.maximum(ptr, 0)], 0.0)
        noise = math.sqrt(noise_cycle[k % len(noise_cycle)]) * (unit @ rng.standard_normal((2, chains))).T
        f0, f1 = forcing[k % len(forcing)]
        f = f0 + f1 * o * dt
        for key in keys:
            fk = f if key != "noise" else 0.0
            f1k = f1 if key != "noise" else 0.0
            acc = acting[key] + fk
            e_new = e[key] + ed[key] * dt + acc * dt**2 / 2 + f1k * dt**3 / 6
            ed_new = ed[key] + acc * dt + f1k * dt**2 / 2
            if key != "forcing":
                e_new, ed_new = e_new + noise[:, 0], ed_new + noise[:, 1]
            e[key], ed[key] = e_new, ed_new
    for key in keys:  # the trapezoid's last half weight at the end of the window
        sum_e2[key] += e[key] ** 2 * dt / 2
    T = periods * h
    means = {f"e2 {key}": sum_e2[key] / T for key in keys} | {f"w2 {key}": sum_w2[key] / T for key in keys}
    return means | {"e2 starts": starts / periods}


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_the_prediction_equals_a_monte_carlo_simulation_of_the_same_loop(case: Case) -> None:
    prediction = _engine(case)
    assert prediction.stable
    mc = _monte_carlo(case, chains=400, periods=1500, burn=100, seed=11)
    e2 = prediction.mean_square(np.diag([1.0, 0.0, 0.0]))
    w2 = prediction.mean_square(np.diag([0.0, 0.0, 1.0]))
    expected = {
        "e2 noise": e2.stochastic,
        "e2 forcing": e2.deterministic,
        "e2 both": e2.total,
        "w2 noise": w2.stochastic,
        "w2 forcing": w2.deterministic,
        "w2 both": w2.total,
        "e2 starts": prediction.mean_square_at_starts(
            np.diag([1.0] + [0.0] * (prediction.covariance.shape[0] - 1))
        ).total,
    }
    for key, value in expected.items():
        per_chain = mc[key]
        mean = float(np.mean(per_chain))
        # the chains are independent: the standard error of their mean is their spread / √chains; 4 of
        # them (a false alarm about once in 16000 comparisons).  The burn-in (100 periods, the closed
        # loop's radius √ρ ≤ 0.8 per period: 0.8^100 ≈ 2e-10) and the trapezoid on dt = h/10 (relative
        # bias about dt² K0 / 6 ≈ 2e-5) add the 1e-4 relative; a loop without jitter has a
        # deterministic forcing-driven part, its chains identical, and only that bias.
        se = float(np.std(per_chain, ddof=1)) / math.sqrt(len(per_chain))
        assert abs(mean - value) <= 4.0 * se + 1e-4 * abs(value), f"{key}: MC {mean:.6g} ± {se:.2g}, engine {value:.6g}"


# --- closed forms of the loop itself ----------------------------------------------------------------


@pytest.mark.parametrize(
    "timing",
    [
        Timing.delay(0.05),
        Timing.delay(0.05, 0.02),
        Timing.delay(0.05, 0.08),
        Timing.delays(0.05, [0.0, 0.01, 0.05], [0.2, 0.5, 0.3]),
        Timing(0.05, (TimingMode(0.5, 0.0, 0.01), TimingMode(0.5, 0.02, 0.04))),
    ],
    ids=["periodic", "delay", "delay beyond Ts", "jittered delay", "jittered sampling"],
)
def test_a_constant_disturbance_leaves_the_error_at_its_static_offset(timing: Timing) -> None:
    # ë = w + f with f constant: e = f/K0, ė = 0, w = -f is a fixed point of the sampled loop at every
    # instant (ë = 0 throughout, whatever the delay or jitter), so the deterministic RMS of e is |f|/K0
    # exactly and that of ė is 0; round-off only (1e-12 relative)
    K0, K1, f = 10.0, 5.0, 0.7
    plant = double_integrator(forcing=[1.0])
    result = predict(plant, pd_controller(K0, K1), timing, Forcing([[f]]))
    assert result.rms([1.0, 0.0]).deterministic == pytest.approx(f / K0, rel=1e-12)
    # ė's mean square is round-off of (f/K0)²-sized terms (a few ulps: 1e-13 of it), its root much larger
    assert result.mean_square(np.diag([0.0, 1.0])).deterministic == pytest.approx(0.0, abs=1e-13 * (f / K0) ** 2)
    assert result.rms([0.0, 0.0, 1.0]).deterministic == pytest.approx(f, rel=1e-12)  # w = -f
    assert result.rms([1.0, 0.0]).stochastic == 0.0


@pytest.mark.parametrize("h", [1e-3, 1e-4])
def test_fast_sampling_tends_to_the_continuous_loops_variance(h: float) -> None:
    # ë + K1 ė + K0 e = white noise of density q: Var e = q / (2 K0 K1), Var ė = q / (2 K1), E[e ė] = 0 (the
    # continuous Lyapunov equation A P + P A' + diag(0, q) = 0 of A = [[0, 1], [-K0, -K1]], entry by entry:
    # P12 = 0, P22 = K0 P11, 2 K1 P22 = q).  The ZOH's deviation from the continuous law is of first order
    # in h: measured relative errors 0.20 K1 h (e²) and 0.70 K1 h (ė²) at h = 1e-2 … 1e-4; bound K1 h
    K0, K1, q = 10.0, 5.0, 0.3
    result = predict(*double_integrator_loop(K0, K1, h, accel_noise=q))
    assert result.rms([1.0, 0.0]).total ** 2 == pytest.approx(q / (2 * K0 * K1), rel=K1 * h)
    assert result.rms([0.0, 1.0]).total ** 2 == pytest.approx(q / (2 * K1), rel=K1 * h)


def test_a_cycle_of_one_loop_repeated_is_that_loop() -> None:
    # the periodic solver (monodromy, Lyapunov over the cycle; stacked second moments over the cycle)
    # on N copies of one loop gives the loop's own stationary moments: a consistency check of the
    # cycle's code path against the single-period one (the Monte-Carlo case above is the independent
    # check of a truly time-varying cycle); round-off of N products (1e-10)
    plant = double_integrator(accel_noise=0.2, forcing=[1.0, 0.0], forcing_dynamics=[[0.0, 1.0], [0.0, 0.0]])
    controller = pd_controller(10.0, 5.0, 1e-4, 1e-3, 1e-2)
    for timing in (Timing.delay(0.1, 0.03), Timing.delays(0.1, [0.0, 0.06], [0.4, 0.6])):
        single = predict(plant, controller, timing, Forcing([[0.5, 2.0]]))
        cycle = predict([plant] * 4, [controller] * 4, timing, Forcing([[0.5, 2.0]] * 4))
        for got, want in (
            (cycle.moment_stochastic, single.moment_stochastic),
            (cycle.moment_deterministic, single.moment_deterministic),
        ):
            # E[e ė] averages to 0 (d/dt E[e²] = 2 E[e ė]): absolute round-off, relative to the matrix
            np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-12 * np.max(np.abs(want)))
        assert cycle.spectral_radius == pytest.approx(single.spectral_radius, rel=1e-10)


# --- bad input: one line naming the value ---------------------------------------------------------


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda: Timing.delay(0.0), r"^h = 0\.0: it must be a finite number > 0 \[s\]$"),
        (lambda: Timing.sampling_jitter(0.01, 0.01), r"^jitter = 0\.01 s: it must be in \[0, h\) = \[0, 0\.01\)$"),
        (
            lambda: Timing.sampling_jitter(0.01, 0.006, 0.005),
            r"^delay 0\.005 s with a jitter of 0\.006 s: jitter \+ delay must be in \[0, h\] = \[0, 0\.01\] \(a torque",
        ),
        (
            lambda: Timing.sampling_jitter(0.01, 0.001, 0.0, "gauss"),
            r"^distribution = .gauss.: it must be .uniform. or .normal.$",
        ),
        (lambda: Timing.delay(0.01, -0.001), r"^delay -0\.001 s: it must be a finite number >= 0$"),
        (lambda: Timing.delay(0.01, math.nan), r"^delay nan s: it must be a finite number >= 0$"),
        (
            lambda: Timing.delays(0.01, [0.0, 0.015], [0.5, 0.5]),
            r"^delays 0\.0 … 0\.015 s span more than one period h = 0\.01 s: .*one whole d$",
        ),
        (lambda: Timing.delays(0.01, [0.0, 0.005], [0.5]), r"^2 delays and 1 probabilities: one probability per"),
        (lambda: Timing.delays(0.01, [0.0, 0.005], [0.5, 0.6]), r"^probabilities sum to 1\.1: they must sum to 1$"),
        (lambda: Timing(0.01, (TimingMode(1.0, 0.0, 0.02),)), r"^actuation offset 0\.02 s: it must be in \[0, h\]"),
        (lambda: Timing(0.01, (TimingMode(1.0, 0.005, 0.002),)), r"^actuation offset 0\.002 s before the sample"),
        (lambda: Timing(0.01, (TimingMode(0.0, 0.0, 0.0),)), r"^probability 0\.0: it must be in \(0, 1\]$"),
        (lambda: Timing(0.01, (), 0), r"^modes: at least one timing mode$"),
        (lambda: Timing("0.01", ((1.0, 0.0, 0.0),)), r"^h = '0\.01': it must be a number$"),
        (
            lambda: Timing(0.01, ((1.0, 0.0),)),
            r"^modes = \(\(1\.0, 0\.0\),\): \(probability, sample, actuation\) triples$",
        ),
        (lambda: Timing.delay(0.01, None), r"^delay = None: it must be a number$"),  # type: ignore[arg-type]
        (lambda: Timing(0.01, ((1.0, 0.0, 0.0),), -1), r"^whole_samples = -1: it must be an integer >= 0$"),
        (
            lambda: Timing(0.01, ((0.5, 0.0, 0.001), (0.5, 0.002, 0.003)), 1),
            r"^sampling offsets \[0\.0, 0\.002\] s vary with a delay of 1 whole samples: jittered sampling needs",
        ),
        (
            lambda: Plant([[0.0, 1.0], [0.0, 0.0]], [[0.0, 1.0]]),
            r"^B: shape \(1, 2\), it must be \(2, m\): a row per state$",
        ),
        (lambda: Plant([[0.0]], [[1.0]], R1c=[[-1.0]]), r"^R1c: it must be positive semidefinite$"),
        (
            lambda: Plant([[0.0, 1.0], [0.0, 0.0]], [0.0, 1.0], Q1=[[1.0, 1.0], [0.0, 1.0]]),
            r"^Q1: it must be symmetric$",
        ),
        (lambda: Plant([[math.inf]], [[1.0]]), r"^A: it must be finite$"),
        (lambda: Plant([[0.0, 1.0], [0.0]], [[1.0]]), r"^A: \[\[0\.0, 1\.0\], \[0\.0\]\] is not a matrix of numbers$"),
        (lambda: pd_controller(10.0, "five"), r"^K1 = 'five': it must be a finite number$"),
        (lambda: Controller(np.eye(2), [[1.0, "x"]]), r"^Dc: \[\[1\.0, 'x'\]\] is not a matrix of numbers$"),
        (lambda: Controller(np.eye(2), [[1.0, 2.0]], Ru=[[-1.0]]), r"^Ru: it must be positive semidefinite$"),
        (
            lambda: predict(double_integrator(), Controller(np.eye(3), np.ones((1, 3))), Timing.delay(0.01)),
            r"^controller: Cy is \(3, 3\) and Dc \(1, 3\) for a plant of 2 states and 1 inputs$",
        ),
        (
            lambda: predict([double_integrator()] * 2, [pd_controller(1.0, 1.0)] * 3, Timing.delay(0.01)),
            r"^2 plants in a cycle of 3 periods: 1 or 3$",
        ),
        (
            lambda: predict(double_integrator(), pd_controller(1.0, 1.0), Timing.delay(0.01), Forcing([[1.0]])),
            r"^forcing: 1 columns for a plant with E of 0$",
        ),
    ],
)
def test_bad_input_is_one_line_naming_the_value(make: object, message: str) -> None:
    with pytest.raises(ConfigError, match=message) as raised:
        make()  # type: ignore[operator]
    assert "\n" not in str(raised.value)


# --- the controller FMU's jitter as a discrete distribution ----------------------------------------


@pytest.mark.parametrize("distribution", ["uniform", "normal"])
def test_the_discretised_jitter_has_the_controllers_own_bin_probabilities(distribution: str) -> None:
    # the controller's clock (fmu_src/mk_onboard.py) draws the jitter itself: 100 000 of its draws fall
    # into the bins with the probabilities the Timing gives them, within 4 binomial standard errors
    from fmu_src.mk_onboard import SampleClock
    from fmu_src.mk_variables import JITTER_DISTRIBUTIONS

    Ts, J, tau, points, n = 0.01, 0.006, 0.003, 12, 100_000
    timing = Timing.sampling_jitter(Ts, J, tau, distribution, points)
    clock = SampleClock(Ts, tau, J, JITTER_DISTRIBUTIONS[distribution], seed=7)
    draws = np.array([clock.sample_time(k) - k * Ts for k in range(n)])
    # t_k - k Ts loses the bits of j_k below the ulp of t_k (1e-13 s at k = 1e5): the outer edges widened by 1e-9 s
    edges = np.linspace(0.0, J, points + 1)
    edges[0], edges[-1] = -1e-9, J + 1e-9
    counts = np.histogram(draws, bins=edges)[0]
    assert counts.sum() == n  # every draw in [0, J)
    for count, mode, i in zip(counts, timing.modes, range(points), strict=True):
        assert mode.sample == pytest.approx((i + 0.5) * J / points, rel=1e-12)  # the bin's midpoint
        assert mode.actuation == pytest.approx(mode.sample + tau, rel=1e-12)
        se = math.sqrt(mode.probability * (1 - mode.probability) / n)
        assert abs(count / n - mode.probability) <= 4 * se


def test_the_jitters_discretisation_converges_at_second_order() -> None:
    # midpoints of equal bins: the error of a smooth statistic falls as 1/points²; doubling the points
    # divides the change by about 4 (between 3 and 5 allowed: the rule's leading term dominates)
    loop = double_integrator(accel_noise=0.3), pd_controller(10.0, 5.0, 1e-6, 1e-5, 1e-3)

    def rms(points: int) -> float:
        return predict(*loop, Timing.sampling_jitter(0.05, 0.03, 0.01, "uniform", points)).rms([1.0, 0.0]).total

    values = [rms(points) for points in (4, 8, 16, 32)]
    changes = np.abs(np.diff(values))
    ratios = changes[:-1] / changes[1:]
    assert np.all((ratios > 3.0) & (ratios < 5.0)), ratios


# --- a reference whose acceleration changes inside a period ----------------------------------------


@pytest.mark.parametrize(("sample", "tau"), [(0.0, 0.0), (0.0, 0.02), (0.01, 0.02)])
def test_the_tracking_error_of_a_harmonic_reference_equals_an_ode_integration(sample: float, tau: float) -> None:
    # ζ_d = A1 cos(ω t) + A2 cos(2 ω t + φ); the law samples at t_s = kh + s, w_k = ζ̈_d(t_s) - K1 ė(t_s) -
    # K0 e(t_s), held from t_s + τ: the error ë = w - ζ̈_d(t) integrated by DOP853 (rtol 1e-12) event by
    # event, with ∫ e² dt and ∫ w² dt as two more states, over one cycle after 10 cycles of transient (the
    # loop's radius is about 0.88 per period: 0.88^400 ≈ 1e-22). Tolerance 1e-9 relative: the integrator's
    # (measured: 2e-13).
    K0, K1, h, N = 10.0, 5.0, 0.05, 40
    omega = 2 * math.pi / (N * h)
    harmonics = [(0.5, omega, 0.0), (0.2, 2 * omega, 0.7)]

    def acc(t: float) -> float:
        return sum(-A * w * w * math.cos(w * t + phi) for A, w, phi in harmonics)

    def flow(t0: float, t1: float, state: np.ndarray, w: float) -> np.ndarray:
        if t1 <= t0:
            return state
        sol = scipy.integrate.solve_ivp(
            lambda t, s: [s[1], w - acc(t), s[0] ** 2, w * w],
            (t0, t1),
            state,
            method="DOP853",
            rtol=1e-12,
            atol=1e-16,
        )
        return sol.y[:, -1]

    state = np.zeros(4)
    w_old = 0.0
    burn = 10 * N
    for k in range(burn + N):
        if k == burn:
            state[2:] = 0.0
        t = k * h
        state = flow(t, t + sample, state, w_old)
        w_new = acc(t + sample) - K1 * state[1] - K0 * state[0]
        state = flow(t + sample, t + sample + tau, state, w_old)
        state = flow(t + sample + tau, t + h, state, w_new)
        w_old = w_new
    e2, w2 = state[2] / (N * h), state[3] / (N * h)
    plant, controller, _, forcing = double_integrator_tracking(K0, K1, h, harmonics, N)
    timing = Timing(h, (TimingMode(1.0, sample, sample + tau),))
    result = predict(plant, controller, timing, forcing)
    assert result.mean_square(np.diag([1.0, 0.0, 0.0])).deterministic == pytest.approx(e2, rel=1e-9)
    assert result.mean_square(np.diag([0.0, 0.0, 1.0])).deterministic == pytest.approx(w2, rel=1e-9)


def test_the_circle_under_the_double_integrator_is_the_issues_figure() -> None:
    # issue 11 measured the double integrator's prediction on the circle (12) at Ts = 10 ms: about
    # 2.4e-4 m (RMS of |e| over both axes); computed here from the engine: 2.36e-4 m (to 2 digits)
    Ts, N, w = 0.01, 800, math.pi / 4
    parts = [
        predict(*double_integrator_tracking(10.0, 5.0, Ts, [(1.0, w, phase)], N)).rms([1.0, 0.0]).total
        for phase in (0.0, -math.pi / 2)
    ]
    assert math.hypot(*parts) == pytest.approx(2.4e-4, abs=0.05e-4)
