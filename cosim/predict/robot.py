"""The robot's sampled loop linearised along the reference: a periodic linear time-varying system.

The double integrator with a zero-order hold is not the robot's loop: the controller holds a
*torque*, and the feedback linearisation that makes ζ̈ = w exact at t_k drifts with the robot's
state until t_k+1.  Here the loop is linearised along the motion that tracks the reference
exactly, with the torques held, as it runs in the co-simulation (true-state feedback,
Gauss–Seidel, optional computation delay τ):

1. **The nominal motion** ``s*(t)``, ``u*(t)``: the continuous-time closed loop (plant (3)–(4)
   of ``fmu_src.mk_model``, the float64 law (8)–(10) the controller FMU runs) integrated by
   DOP853 at rtol = atol = 1e-12 from a state on the reference at t = 0 — ζ = ζ_d, ζ̇ = ξ_d,
   heading along ξ_d (or ``theta_rest`` where the reference stands still), the wheel speeds
   solved from ζ̇ = v·(cos θ, sin θ) + e·θ̇·(−sin(θ+δ), cos(θ+δ)).  With the controller's model
   equal to the plant, ζ*(t) = ζ_d(t) exactly (the error obeys ë + K1·ė + K0·e = 0 from 0); the
   heading is the loop's zero dynamics, θ̇ = |ξ_d|/e·sin(ψ − θ) for δ = 0, which settles on the
   reference's periodic orbit within the first period (rate |ξ_d|/e ≥ 0.69 /s on the Lissajous
   figure, 7.9 /s on the circle): the linearisation uses the second period, ``[P, 2P]``.
2. **The sampled loop about it**, per interval [t_k, t_k+1] (the state ``z = (x, y, θ, η1, η2)``:
   the wheel angles enter the plant only through θ = R/(2d)(φ2 − φ1), and their sum is a mode that
   neither the law nor ζ sees): the variational equations ``ż = A(t) z + B·δu`` along s*(t) with
   the torque held, integrated by classical RK4 for all intervals at once (the plant is affine in
   the torque with a constant B = (0, 0, 0, M⁻¹·2d²/R), so A(t) alone varies), give
   ``Φ_k`` and the input matrices ``Γ_k^a`` (of the previous torque, acting over [t_k, t_k + τ))
   and ``Γ_k^b`` (of this sample's, over [t_k + τ, t_k+1)); the law's Jacobian ``K_k`` at
   ``(s*(t_k), t_k)`` is exact (forward-mode derivatives through ``mk_law.control_law``, the one
   place the law is written); the deterministic forcing of holding is
   ``d_k = ∫ Φ(t_k+1, s)·B·(u_held − u*(s)) ds`` with ``u_held = u*(t_k−1)`` before t_k + τ and
   ``u*(t_k)`` after.  The closed loop ``w_k = (δz_k, δu_k−1)``,
   ``δz_k+1 = (Φ_k + Γ_k^b K_k) δz_k + Γ_k^a δu_k−1 + d_k``, ``δu_k = K_k δz_k``, is periodic with
   the reference: P = 8 s for the circle (12), 64 s for the Lissajous figure (13) (cos(πt/32) has
   period 64 s); Ts must divide P.
3. **The prediction**: the periodic steady state ``w_0 = (I − Ψ)⁻¹ w_N`` (Ψ the monodromy
   matrix, the product of the F_k over one period; w_N the response from w_0 = 0), the output
   ``δζ = C(t)·δz`` at every point of the output grid (the co-simulation's rows, intersample
   included), and its RMS over a window as ``cosim.mk_metrics.window_rms`` takes it.

4. **Noise** (the stochastic part, added in quadrature): DAC rounding as white noise of variance
   LSB²/12 on each applied torque, by a periodic Lyapunov recursion (``_torque_noise_variance``);
   with odometry feedback (``feedback="odometry"``, backward-difference rates) the estimator
   linearised about itself run on the nominal motion, and encoder quantisation as white noise of
   variance q²/12 on each reading, carried forward from t = 0 (``_odometry``: the odometry's pose
   error is corrected by nothing, so there is no periodic steady state).  The wheel-rate estimate's
   error η̂_i − η_i at the samples in the window is a row of the same affine map: its RMS per wheel is
   exact in the linear model; the largest of the two (the controller's ``velocity_error``) takes the
   noise as Gaussian (``_rate_errors``).

5. **Jitter** (``jitter`` J, ``jitter_distribution``; true-state feedback, no DAC, J + τ ≤ Ts): the
   controller samples at t_k = k·Ts + j_k (``mk_onboard.SampleClock``: j_k i.i.d. on [0, J)), its torque
   acting from t_k + τ.  j_k is discretised as ``linear.Timing.sampling_jitter`` does (8 midpoint bins,
   ``jitter_points``), and the loop, linearised along the same nominal motion, becomes a Markov jump
   linear system over those values: the interval map from t_k to t_k+1 depends on (j_k, j_k+1).  It is
   affine in the step's vector ``ŵ_k = (δz(t_k), u_k−1 − u*(t_k), 1)`` and splits at the nominal
   instant (k+1)·Ts, which lies after t_k + τ: a *head* from t_k to (k+1)·Ts that depends on j_k only
   (the law's Jacobian and u* at the jittered t_k, the previous torque until t_k + τ), then a *tail*
   from (k+1)·Ts to t_k+1 that depends on j_k+1 only — so N·n variational integrations (RK4, as in 2)
   instead of N·n².  The second moments conditioned on the mode, ``M^a_k = E[ŵ_k ŵ_kᵀ; j_k = a]``, obey
   ``S_k = Σ_a H_k^a M^a_k H_k^aᵀ``, ``M^b_k+1 = p_b·T_k+1^b S_k T_k+1^bᵀ``, run period after period
   from the nominal until the sum changes by less than 1e-12 (stationary).  Beside it the same
   recursion without the forcing, from p_a·I, renormalised each period, is a power iteration of the
   mean-square operator: its growth per period (after at least 5000 samples) is the mean-square
   spectral radius, whose square root is reported as ``spectral_radius`` (it tends to the periodic
   loop's as J → 0); below 1 the loop is mean-square stable.  The mean square of δζ over the window is the time
   integral over the RK4 nodes of each head and tail (the trapezoid rule), divided by the window's
   length.  Its *deterministic* part is that of the conditional mean given the step's instants, its
   *stochastic* part the state's spread about it (carried from earlier instants).  Jitter's effect is of
   second order in J (a shift of all instants by E[j] changes nothing over a whole period of the
   reference): the spread of the intervals' lengths.

Measured (``tests/test_predict_robot.py``): with true-state feedback on the Lissajous figure the
prediction and the co-simulation agree within 4e-7 (relative) at Ts = 10 and 40 ms, τ = 0 … Ts; on
the circle both are ~0.  With jitter (``tests/test_predict_robot_jitter.py``; Ts = 40 ms, J = 20 ms,
where jitter raises the RMS by 2.4 % (uniform, τ = 10 ms) and 2.0 % (half-normal, τ = 0)), the
prediction is within 0.03 % and 0.01 % of the co-simulation's mean over 4 seeds (seed-to-seed spread
0.12 % and 0.16 %), and within 3e-5
of a Monte-Carlo of the same linear model.  The wheel-rate estimate's error with odometry (the
controller's ``velocity_error``) agrees with the co-simulation within 1e-5 (relative) with ideal or
2^22-count encoders.  Where the real loop leaves the theory: the quantisers.  The DAC's and the
encoders' rounding in the co-simulation are not white noise for this slowly moving robot: a 10-bit
DAC changes the co-simulated error by 100 % where the white model says 17 %, and the odometry on
4096-count encoders gives 3 times the white model's error (floor quantisation; with white noise of
the same variance the nonlinear loop agrees with the prediction at 16384 counts and has 1.34 times
its noise variance at 4096).

Neglected: terms of second order in the deviation (a few 1e-4 m, 1e-3 rad), i.e. a relative
error of order 1e-3 of the prediction; the plant's own RK4 error in the co-simulation (below
1e-10 m at 1 ms).  Not modelled: jitter with odometry or a DAC, or with J + τ > Ts, a DAC with
odometry, saturation (the prediction says when its torques exceed ``u_max``: then it does not hold).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np
from scipy.integrate import solve_ivp

from fmu_src import mk_model
from fmu_src.mk_law import LawConstants, control_law, law_constants

__all__ = [
    "REFERENCES",
    "Linearisation",
    "Loop",
    "Nominal",
    "Prediction",
    "ReferenceSpec",
    "input_matrix",
    "law_jacobian",
    "law_torques",
    "linearise",
    "nominal",
    "plant_jacobian",
    "plant_rhs",
    "predict",
]

Pair = tuple[float, float]
Array = np.ndarray[Any, Any]

# -- the references -----------------------------------------------------------------------------------


def _circle_arrays(t: Array) -> tuple[Array, ...]:
    """Circle (12) at times ``t`` < 24 s: zeta_d, xi_d, dxi_d per axis (six arrays)."""
    w = math.pi / 4.0
    c, s = np.cos(w * t), np.sin(w * t)
    return c, s, -w * s, w * c, -w * w * c, -w * w * s


def _lissajous_arrays(t: Array) -> tuple[Array, ...]:
    """Lissajous figure (13) at times ``t`` < 192 s (six arrays)."""
    w1, w2 = math.pi / 32.0, math.pi / 16.0
    c1, s1 = np.cos(w1 * t), np.sin(w1 * t)
    c2, s2 = np.cos(w2 * t), np.sin(w2 * t)
    return c1 - 0.9, s2, -w1 * s1, w2 * c2, -w1 * w1 * c1, -w2 * w2 * s2


@dataclass(frozen=True)
class ReferenceSpec:
    """A reference ζ_d(t) periodic with ``period`` [s] on ``[0, end)``.

    ``function(t) -> (zeta_d, xi_d, dxi_d)`` (as ``mk_model.circle``); ``arrays(t)`` the same on an
    array of times as six arrays (``zeta_d1, zeta_d2, xi_d1, xi_d2, dxi_d1, dxi_d2``), or None (then
    ``function`` is called at every time).  ``theta_rest``: the heading the nominal motion starts
    from where the reference stands still at t = 0 [rad].
    """

    name: str
    function: Callable[[float], tuple[Pair, Pair, Pair]]
    period: float
    end: float = math.inf
    arrays: Callable[[Array], tuple[Array, ...]] | None = None
    theta_rest: float = 0.0

    def at(self, t: Array) -> tuple[Array, ...]:
        """The reference at the times ``t`` (all in ``[0, end)``): six arrays of the shape of ``t``."""
        t = np.asarray(t, dtype=float)
        if self.arrays is not None:
            return tuple(np.broadcast_to(a, t.shape).astype(float) for a in self.arrays(t))
        values = [self.function(float(x)) for x in t.ravel()]
        flat = np.array([(z[0], z[1], v[0], v[1], a[0], a[1]) for z, v, a in values]).reshape(-1, 6)
        return tuple(flat[:, i].reshape(t.shape) for i in range(6))


#: The project's references: circle (12), period 8 s, held from 24 s; Lissajous (13), 64 s, held from 192 s.
REFERENCES = {
    "circle": ReferenceSpec("circle", mk_model.circle, 8.0, 24.0, _circle_arrays),
    "lissajous": ReferenceSpec("lissajous", mk_model.lissajous, 64.0, 192.0, _lissajous_arrays),
}

# -- the plant and the law on arrays ------------------------------------------------------------------


def plant_rhs(z: Array, u: Array, c: mk_model.Coefficients) -> Array:
    """ż of (3)–(4) in the reduced state ``z = (x, y, θ, η1, η2)`` (first axis), torques ``u`` (2, ...)."""
    _x, _y, theta, eta1, eta2 = z
    v, deta = eta1 + eta2, eta2 - eta1
    r1 = c.g_b * u[0] - (-c.c_n * eta2 * deta + c.f_n * eta1)
    r2 = c.g_b * u[1] - (c.c_n * eta1 * deta + c.f_n * eta2)
    return np.array(
        [v * np.cos(theta), v * np.sin(theta), deta / c.d, (c.a * r1 - c.b * r2) / c.det, (c.a * r2 - c.b * r1) / c.det]
    )


def plant_jacobian(z: Array, c: mk_model.Coefficients) -> Array:
    """∂ż/∂z of :func:`plant_rhs` at states ``z`` (5, ...): shape (..., 5, 5)."""
    _x, _y, theta, eta1, eta2 = z
    v = eta1 + eta2
    ct, st = np.cos(theta), np.sin(theta)
    A = np.zeros((*np.shape(theta), 5, 5))
    A[..., 0, 2], A[..., 0, 3], A[..., 0, 4] = -v * st, ct, ct
    A[..., 1, 2], A[..., 1, 3], A[..., 1, 4] = v * ct, st, st
    A[..., 2, 3], A[..., 2, 4] = -1.0 / c.d, 1.0 / c.d
    # r1 = g_b u1 + c_n η2 (η2 − η1) − f_n η1, r2 = g_b u2 − c_n η1 (η2 − η1) − f_n η2
    r1_1, r1_2 = -(c.c_n * eta2 + c.f_n), c.c_n * (2.0 * eta2 - eta1)
    r2_1, r2_2 = -c.c_n * (eta2 - 2.0 * eta1), -(c.c_n * eta1 + c.f_n)
    A[..., 3, 3], A[..., 3, 4] = (c.a * r1_1 - c.b * r2_1) / c.det, (c.a * r1_2 - c.b * r2_2) / c.det
    A[..., 4, 3], A[..., 4, 4] = (c.a * r2_1 - c.b * r1_1) / c.det, (c.a * r2_2 - c.b * r1_2) / c.det
    return A


def input_matrix(c: mk_model.Coefficients) -> Array:
    """∂ż/∂u of :func:`plant_rhs`, constant: B = (0, 0, 0, M⁻¹·g_b), shape (5, 2)."""
    B = np.zeros((5, 2))
    B[3] = c.a * c.g_b / c.det, -c.b * c.g_b / c.det
    B[4] = -c.b * c.g_b / c.det, c.a * c.g_b / c.det
    return B


class _Jet:
    """Numbers of ``control_law`` as numpy arrays with forward-mode derivatives (``_Dual``) where they vary."""

    def const(self, v: Any) -> Any:
        return v

    def value(self, a: Any) -> Any:
        return a

    def add(self, a: Any, b: Any) -> Any:
        av, ag = _parts(a)
        bv, bg = _parts(b)
        return _dual(av + bv, ag if bg is None else (bg if ag is None else ag + bg))

    def sub(self, a: Any, b: Any) -> Any:
        av, ag = _parts(a)
        bv, bg = _parts(b)
        return _dual(av - bv, ag if bg is None else (-bg if ag is None else ag - bg))

    def neg(self, a: Any) -> Any:
        av, ag = _parts(a)
        return _dual(-av, None if ag is None else -ag)

    def mul(self, a: Any, b: Any) -> Any:
        av, ag = _parts(a)
        bv, bg = _parts(b)
        g = None
        if ag is not None:
            g = ag * np.asarray(bv)[..., None]
        if bg is not None:
            gb = bg * np.asarray(av)[..., None]
            g = gb if g is None else g + gb
        return _dual(av * bv, g)

    def sin_cos(self, a: Any) -> tuple[Any, Any]:
        av, ag = _parts(a)
        s, c = np.sin(av), np.cos(av)
        if ag is None:
            return s, c
        return _Dual(s, ag * c[..., None]), _Dual(c, -ag * s[..., None])

    def divisor(self, exact: Callable[[], Any], reciprocal: float) -> Any:
        return exact()  # the float64 law divides by the divisor computed at the sample

    def div(self, a: Any, by: Any) -> Any:
        av, ag = _parts(a)
        bv, bg = _parts(by)
        v = av / bv
        g = None if ag is None else ag / np.asarray(bv)[..., None]
        if bg is not None:
            gb = -bg * np.asarray(v / bv)[..., None]
            g = gb if g is None else g + gb
        return _dual(v, g)


class _Dual:
    __slots__ = ("g", "v")

    def __init__(self, v: Any, g: Array) -> None:
        self.v, self.g = v, g


def _parts(a: Any) -> tuple[Any, Array | None]:
    return (a.v, a.g) if isinstance(a, _Dual) else (a, None)


def _dual(v: Any, g: Array | None) -> Any:
    return v if g is None else _Dual(v, g)


def _law_ref(ref: Sequence[Array]) -> tuple[Pair, Pair, Pair]:
    zd1, zd2, xd1, xd2, ad1, ad2 = ref
    return (zd1, zd2), (xd1, xd2), (ad1, ad2)  # type: ignore[return-value]


def law_torques(k: LawConstants, z: Array, ref: Sequence[Array]) -> tuple[Array, Array]:
    """The float64 law (8)–(10) on arrays: torques ``u`` (2, n) and control points ζ (2, n) at states ``z`` (5, n)."""
    x, y, theta, eta1, eta2 = z
    (u1, u2), (z1, z2) = control_law(_Jet(), k, x, y, theta, eta1, eta2, _law_ref(ref))
    return np.array([u1, u2]), np.array([z1, z2])


def law_jacobian(k: LawConstants, z: Array, ref: Sequence[Array]) -> tuple[Array, Array]:
    """Torques (2, n) of the law at states ``z`` (5, n) and their Jacobian ∂u/∂z, shape (n, 2, 5).

    Exact to round-off: forward-mode derivatives through ``mk_law.control_law``.
    """
    n = np.shape(z[0])[0]
    inputs: list[Any] = []
    for i in range(5):
        seed = np.zeros((n, 5))
        seed[:, i] = 1.0
        inputs.append(_Dual(np.asarray(z[i], dtype=float), seed))
    x, y, theta, eta1, eta2 = inputs
    (u1, u2), _ = control_law(_Jet(), k, x, y, theta, eta1, eta2, _law_ref(ref))
    values = np.array([_parts(u1)[0], _parts(u2)[0]])
    jac = np.zeros((n, 2, 5))
    for row, u in enumerate((u1, u2)):
        grad = _parts(u)[1]
        if grad is not None:
            jac[:, row, :] = grad
    return values, jac


def _control_point_jacobian(theta: Array, e: float, delta: float) -> Array:
    """C(t) = ∂ζ/∂z of (5) at headings ``theta``: shape (..., 2, 5)."""
    C = np.zeros((*np.shape(theta), 2, 5))
    C[..., 0, 0] = 1.0
    C[..., 1, 1] = 1.0
    C[..., 0, 2] = -e * np.sin(theta + delta)
    C[..., 1, 2] = e * np.cos(theta + delta)
    return C


# -- the configuration --------------------------------------------------------------------------------


@dataclass(frozen=True)
class Loop:
    """One configuration of the sampled loop with true-state feedback.

    ``Ts`` the controller's period, ``delay`` τ (0 ≤ τ ≤ Ts) [s]; ``trajectory`` a name of
    :data:`REFERENCES` or a :class:`ReferenceSpec`; ``plant`` the robot, ``model`` the controller's
    copy of it (None: the plant's); ``gains`` the control point (e, δ) and K0, K1; ``u_max`` the
    torque limit [N·m]; ``dt`` the output grid [s] (the co-simulation's base step; None: the
    largest step ≤ 1 ms that divides Ts); ``window`` ``(start, stop)`` [s] of the RMS (None: one
    period); ``h_int`` the longest RK4 step of the variational equations [s]; ``dac_bits`` the DAC
    (0: ideal); ``feedback`` ``ideal`` (true state) or ``odometry``, with ``encoder_counts`` (0: ideal)
    and ``velocity_estimator`` ``backward`` or ``least_squares`` over ``velocity_window`` samples: the
    controller FMU's parameters of those names.
    """

    Ts: float
    delay: float = 0.0
    trajectory: str | ReferenceSpec = "lissajous"
    plant: mk_model.Robot = mk_model.PAPER_ROBOT
    model: mk_model.Robot | None = None
    gains: mk_model.Controller = mk_model.PAPER_CONTROLLER
    u_max: float = 1.5
    dt: float | None = None
    window: tuple[float, float] | None = None
    h_int: float = 0.002
    dac_bits: int = 0
    feedback: str = "ideal"
    encoder_counts: int = 0
    velocity_estimator: str = "backward"
    velocity_window: int = 4
    jitter: float = 0.0
    jitter_distribution: str = "uniform"
    jitter_points: int = 8

    def __post_init__(self) -> None:
        if self.feedback not in ("ideal", "odometry"):
            raise ValueError(f"feedback = {self.feedback!r} is not allowed; choose one of: ideal, odometry")
        if not (isinstance(self.encoder_counts, int) and self.encoder_counts >= 0):
            raise ValueError(f"encoder_counts = {self.encoder_counts!r} is not allowed: it must be >= 0 (0: ideal)")
        if self.encoder_counts and self.feedback != "odometry":
            raise ValueError("encoder_counts needs feedback = odometry: the true-state feedback reads no encoder")
        if not (math.isfinite(self.Ts) and self.Ts > 0.0):
            raise ValueError(f"Ts = {self.Ts!r} is not allowed: the sampling period must be > 0")
        _ = self.dac_lsb  # refuses a DAC resolution the FMU refuses
        if self.velocity_estimator not in ("backward", "least_squares"):
            raise ValueError(
                f"velocity_estimator = {self.velocity_estimator!r} is not allowed; "
                "choose one of: backward, least_squares"
            )
        if not (isinstance(self.velocity_window, int) and self.velocity_window >= 2):
            raise ValueError(f"velocity_window = {self.velocity_window!r} is not allowed: it must be >= 2")
        if not (math.isfinite(self.jitter) and 0.0 <= self.jitter < self.Ts):
            raise ValueError(f"jitter = {self.jitter!r} is not allowed: 0 <= jitter < Ts = {self.Ts!r} s")
        if self.jitter_distribution not in ("uniform", "normal"):
            raise ValueError(
                f"jitter_distribution = {self.jitter_distribution!r} is not allowed; choose one of: uniform, normal"
            )
        if not (isinstance(self.jitter_points, int) and self.jitter_points >= 1):
            raise ValueError(f"jitter_points = {self.jitter_points!r} is not allowed: it must be >= 1")
        if self.jitter > 0.0:
            if self.jitter + self.delay > self.Ts * (1.0 + 1e-12):
                raise ValueError(
                    f"jitter {self.jitter!r} s with a delay of {self.delay!r} s is not modelled: "
                    f"jitter + delay must be <= Ts = {self.Ts!r} s (a torque acting after the next sample)"
                )
            if self.feedback != "ideal" or self.dac_bits:
                raise ValueError("jitter with odometry feedback or a DAC is not modelled yet")

    @property
    def dac_lsb(self) -> float:
        """The DAC's step [N·m] (``mk_sensors.dac``: levels k·LSB over ±u_max), 0 for an ideal DAC."""
        if self.dac_bits == 0:
            return 0.0
        if not 2 <= self.dac_bits <= 32:
            raise ValueError(f"dac_bits = {self.dac_bits!r} is not allowed: 0 (ideal) or 2..32")
        return self.u_max / (2 ** (self.dac_bits - 1) - 1)

    @property
    def reference(self) -> ReferenceSpec:
        if isinstance(self.trajectory, ReferenceSpec):
            return self.trajectory
        try:
            return REFERENCES[self.trajectory]
        except KeyError:
            raise ValueError(
                f"trajectory = {self.trajectory!r} is not allowed; choose one of: {', '.join(REFERENCES)}"
            ) from None

    @property
    def grid_step(self) -> float:
        if self.dt is not None:
            return self.dt
        return self.Ts / math.ceil(self.Ts / 0.001 - 1e-9)


def _count(what: str, whole: float, part: float) -> int:
    """``whole / part`` as an integer, or a ValueError saying that ``part`` must divide ``whole``."""
    n = round(whole / part)
    if n < 1 or abs(n * part - whole) > 1e-9 * whole:
        raise ValueError(f"{what}: {part!r} s must divide {whole!r} s")
    return n


# -- 1. the nominal motion ----------------------------------------------------------------------------


class _Dense:
    """DOP853's dense output (scipy's ``OdeSolution`` of ``Dop853DenseOutput`` pieces) evaluated at once.

    The same polynomials, evaluated by the same operations as scipy's ``Dop853DenseOutput`` (so the
    same values), but for all times in one vectorised pass instead of one call per step: the
    prediction evaluates the nominal at some 1e5 times.
    """

    def __init__(self, solution: Any) -> None:
        pieces = solution.interpolants
        self.ts = np.asarray(solution.ts, dtype=float)
        self.t_old = np.array([p.t_old for p in pieces])
        self.h = np.array([p.h for p in pieces])
        self.y_old = np.array([p.y_old for p in pieces])  # (S, n)
        self.F = np.array([p.F for p in pieces])  # (S, 7, n)

    def __call__(self, t: Array) -> Array:
        """The solution at times ``t`` (1-D): shape (n, len(t)); a time at a step's end is the earlier step's."""
        seg = np.clip(np.searchsorted(self.ts, t, side="left") - 1, 0, self.t_old.size - 1)
        x = ((t - self.t_old[seg]) / self.h[seg])[:, None]
        y = np.zeros((t.size, self.y_old.shape[1]))
        F = self.F[seg]
        for i in range(F.shape[1]):
            y += F[:, F.shape[1] - 1 - i]
            if i % 2 == 0:
                y *= x
            else:
                y *= 1 - x
        y += self.y_old[seg]
        return y.T


@dataclass(frozen=True)
class Nominal:
    """The continuous closed loop along the reference: ``state(t)`` (5, n) on ``[0, t0 + period]``, ``wheels(t)``.

    ``t0 = period``: the linearisation's first sample (the heading has settled by then);
    ``periodicity`` the largest difference of the state (θ modulo 2π) one period apart,
    ``tracking`` the largest |ζ − ζ_d| over [t0, t0 + period] on a 1 ms grid [m].
    """

    reference: ReferenceSpec
    plant: mk_model.Coefficients
    law: LawConstants
    solution: Any = field(repr=False)
    t0: float
    period: float
    periodicity: float
    tracking: float
    evaluations: int
    ode: Any = field(repr=False)  # scipy's OdeSolution, which ``solution`` evaluates faster

    def state(self, t: Array) -> Array:
        """s*(t) = (x, y, θ, η1, η2) at times ``t`` (any shape): shape (5, *t.shape)."""
        t = np.asarray(t, dtype=float)
        return np.asarray(self.solution(t.ravel())[:5]).reshape(5, *t.shape)

    def wheels(self, t: Array) -> Array:
        """The wheel angles (φ1, φ2) [rad] of the nominal motion at times ``t``: shape (2, *t.shape).

        From θ and σ = φ1 + φ2 (integrated from 0 at t = 0): φ2 − φ1 = (2d/R)·θ.
        """
        t = np.asarray(t, dtype=float)
        full = self.solution(t.ravel())
        diff = 2.0 * self.plant.d / self.plant.R * full[2]
        return np.array([0.5 * (full[5] - diff), 0.5 * (full[5] + diff)]).reshape(2, *t.shape)

    def torque(self, t: Array) -> Array:
        """u*(t) = the law at (s*(t), t): shape (2, *t.shape)."""
        t = np.asarray(t, dtype=float)
        z = self.state(t.ravel())
        u, _ = law_torques(self.law, z, self.reference.at(t.ravel()))
        return u.reshape(2, *t.shape)


def _on_reference(ref: ReferenceSpec, c: mk_model.Coefficients, e: float, delta: float) -> list[float]:
    """A state at t = 0 with ζ = ζ_d(0), ζ̇ = ξ_d(0), heading along ξ_d(0) (module docstring)."""
    (z1, z2), (xi1, xi2), _ = ref.function(0.0)
    theta = math.atan2(xi2, xi1) if math.hypot(xi1, xi2) > 0.0 else ref.theta_rest
    ct, st = math.cos(theta), math.sin(theta)
    sp, cp = math.sin(theta + delta), math.cos(theta + delta)
    # [[ct, -e sp], [st, e cp]] (v, ω) = ξ_d, determinant e·cos δ
    det = e * math.cos(delta)
    v = (e * cp * xi1 + e * sp * xi2) / det
    omega = (-st * xi1 + ct * xi2) / det
    return [z1 - e * cp, z2 - e * sp, theta, 0.5 * (v - c.d * omega), 0.5 * (v + c.d * omega)]


#: The most right-hand sides DOP853 may evaluate for the nominal motion: some 40 s (measured: 12,017 on the circle
#: with the paper's gains, 325,088 with all gains 1e3, 1,467,125 with 1e4; the count grows with the gains' stiffness).
NOMINAL_EVALUATIONS = 2_000_000


class _TooStiff(Exception):
    """The nominal motion took more than :data:`NOMINAL_EVALUATIONS` evaluations."""


@lru_cache(maxsize=16)
def nominal(
    reference: ReferenceSpec, plant: mk_model.Robot, model: mk_model.Robot, gains: mk_model.Controller
) -> Nominal:
    """The nominal motion (module docstring, 1), on ``[0, 2·period]``; cached (it does not depend on Ts or τ)."""
    pc = mk_model.coefficients(plant)
    law = mk_model.ControlLaw(m=mk_model.coefficients(model), **gains._asdict())
    k = law_constants(law)
    half = pc.d / pc.R
    count = [0]

    def rhs(t: float, z: Array) -> list[float]:
        count[0] += 1
        if count[0] > NOMINAL_EVALUATIONS:  # a stiff loop (huge gains): DOP853's steps shrink without end
            raise _TooStiff
        x, y, theta, eta1, eta2, _sigma = (float(v) for v in z)
        (u1, u2), _ = mk_model.control(law, x, y, theta, eta1, eta2, reference.function(t))
        s6 = (x, y, -theta * half, theta * half, eta1, eta2)  # the wheel angles of the heading θ
        dx, dy, dphi1, dphi2, deta1, deta2 = mk_model.derivatives(s6, u1, u2, pc)
        return [dx, dy, (dphi2 - dphi1) / (2.0 * half), deta1, deta2, dphi1 + dphi2]

    period = reference.period
    t0, t1 = period, 2.0 * period
    if not t1 < reference.end:
        raise ValueError(f"the reference {reference.name} is periodic only until {reference.end} s, not 2 periods")
    z0 = [*_on_reference(reference, pc, gains.e, gains.delta), 0.0]  # and σ = φ1 + φ2 from 0
    try:
        sol = solve_ivp(rhs, (0.0, t1), z0, method="DOP853", rtol=1e-12, atol=1e-12, dense_output=True)
    except _TooStiff:
        raise RuntimeError(
            f"the nominal motion along {reference.name} could not be integrated: more than "
            f"{NOMINAL_EVALUATIONS:,} evaluations of the loop (the paper's gains need some 12,000 on the circle), "
            f"the gains K0 = ({gains.K0_1:g}, {gains.K0_2:g}), K1 = ({gains.K1_1:g}, {gains.K1_2:g}) make it too stiff"
        ) from None
    if not sol.success:
        raise RuntimeError(f"the nominal motion along {reference.name} could not be integrated: {sol.message}")
    a, b = sol.sol(t0)[:5], sol.sol(t1)[:5]
    diff = b - a
    diff[2] = (diff[2] + math.pi) % (2.0 * math.pi) - math.pi
    t = np.linspace(t0, t1, round(period / 0.001) + 1)
    z = sol.sol(t)[:5]
    ref = reference.at(t)
    tracking = float(np.max(np.hypot(*(law_torques(k, z, ref)[1] - np.array(ref[:2])))))
    return Nominal(
        reference, pc, k, _Dense(sol.sol), t0, period, float(np.max(np.abs(diff))), tracking, count[0], sol.sol
    )


# -- 2. the sampled loop about it ---------------------------------------------------------------------


@dataclass(frozen=True)
class Linearisation:
    """The sampled loop linearised along the nominal motion over one period (module docstring, 2).

    Per sample k (``t[k] = t0 + k·Ts``): ``Phi`` (N, 5, 5), ``Gamma_a`` / ``Gamma_b`` (N, 5, 2) of the
    previous / this sample's torque, ``d`` (N, 5) the forcing of holding, ``K`` (N, 2, 5) the law's
    Jacobian, ``u`` (N, 2) the nominal torque u*(t_k).  At the output points ``t_k + j·dt``
    (``j < n_out``) the same quantities from t_k: ``out_Phi`` (N, n_out, 5, 5), ``out_Gamma_a``,
    ``out_Gamma_b``, ``out_d``, and ``C`` (N, n_out, 2, 5), ``offset`` (N, n_out, 2) = ζ* − ζ_d.
    ``Phi6``, ``Gamma_a6``, ``Gamma_b6``, ``d6``: the interval map with the wheel-angle sum
    σ = φ1 + φ2 as a sixth state.
    """

    t: Array
    Ts: float
    delay: float
    dt: float
    Phi: Array
    Gamma_a: Array
    Gamma_b: Array
    d: Array
    K: Array
    u: Array
    out_Phi: Array
    out_Gamma_a: Array
    out_Gamma_b: Array
    out_d: Array
    Phi6: Array
    Gamma_a6: Array
    Gamma_b6: Array
    d6: Array
    C: Array
    offset: Array
    nominal: Nominal

    def closed_loop(self) -> tuple[Array, Array]:
        """``F`` (N, 7, 7) and ``g`` (N, 7) of ``w_k+1 = F_k w_k + g_k``, ``w = (δz, δu_prev)``."""
        N = self.t.size
        F = np.zeros((N, 7, 7))
        F[:, :5, :5] = self.Phi + self.Gamma_b @ self.K
        F[:, :5, 5:] = self.Gamma_a
        F[:, 5:, :5] = self.K
        g = np.zeros((N, 7))
        g[:, :5] = self.d
        return F, g


def _substeps(Ts: float, delay: float, dt: float, h_int: float) -> tuple[list[tuple[float, float, bool]], list[int]]:
    """RK4 substeps ``(start, length, before the delay)`` over [0, Ts], and after which one each output point ends."""
    n_out = _count("the output grid step dt", Ts, dt)
    tol = 1e-9 * Ts
    outs = [j * dt for j in range(n_out)]
    nodes = sorted({*outs, Ts})
    if delay > tol and all(abs(delay - x) > tol for x in nodes):
        nodes = sorted({*nodes, delay})
    steps: list[tuple[float, float, bool]] = []
    ends: dict[float, int] = {0.0: -1}
    for a, b in itertools.pairwise(nodes):
        m = max(1, math.ceil((b - a) / h_int - 1e-9))
        h = (b - a) / m
        for i in range(m):
            steps.append((a + i * h, h, a + i * h < delay - tol))
        ends[b] = len(steps) - 1
    return steps, [ends[min(ends, key=lambda x: abs(x - o))] for o in outs]


def linearise(loop: Loop) -> Linearisation:
    """The matrices of the sampled loop about the nominal motion for ``loop`` (module docstring, 2)."""
    ref = loop.reference
    Ts, tau, dt = loop.Ts, loop.delay, loop.grid_step
    if not (Ts > 0.0 and 0.0 <= tau <= Ts * (1.0 + 1e-12)):
        raise ValueError(f"delay = {tau!r} s is not allowed: 0 <= delay <= Ts = {Ts!r} s")
    N = _count("the sample period Ts", ref.period, Ts)
    model = loop.model if loop.model is not None else loop.plant
    nom = nominal(ref, loop.plant, model, loop.gains)
    B = input_matrix(nom.plant)
    steps, out_at = _substeps(Ts, tau, dt, loop.h_int)
    n_out = len(out_at)
    t = nom.t0 + Ts * np.arange(N)
    # the nominal at every stage time of every interval: t_k + start, + h/2, + h
    rel = np.array([[s, s + 0.5 * h, s + h] for s, h, _ in steps])  # (n_steps, 3)
    times = t[:, None, None] + rel[None, :, :]
    z = nom.state(times)  # (5, N, n_steps, 3)
    # the variational equations with the sample axis last, and only the entries of A that are not 0
    zT = np.moveaxis(z, 1, -1)  # (5, n_steps, 3, N)
    A = np.ascontiguousarray(np.moveaxis(plant_jacobian(zT, nom.plant), (-2, -1), (0, 1)))  # (5, 5, n_steps, 3, N)
    pattern = [(r, j) for r in range(5) for j in range(5) if np.any(A[r, j] != 0.0)]
    ustar, _ = law_torques(nom.law, zT.reshape(5, -1), ref.at(np.moveaxis(times, 0, -1).ravel()))
    BuStar = np.einsum("ij,j...->i...", B, ustar.reshape(2, *zT.shape[1:]))  # (5, n_steps, 3, N)
    u_now = nom.torque(t)  # (2, N)
    u_prev = nom.torque(t - Ts)
    Bu_now, Bu_prev = B @ u_now, B @ u_prev  # (5, N)
    X = np.zeros((5, 10, N))  # [Φ | Γ_a | Γ_b | d] of every interval
    X[:, :5] = np.eye(5)[:, :, None]
    outs = np.zeros((n_out, 5, 10, N))
    outs[0] = X
    j_out = {s: j for j, s in enumerate(out_at) if s >= 0}
    Bcol = B[:, :, None]

    def deriv(Xc: Array, i: int, c: int, before: bool) -> Array:
        D = np.zeros_like(Xc)
        for r, j in pattern:
            D[r] += A[r, j, i, c] * Xc[j]
        if before:
            D[:, 5:7] += Bcol
            D[:, 9] += Bu_prev - BuStar[:, i, c]
        else:
            D[:, 7:9] += Bcol
            D[:, 9] += Bu_now - BuStar[:, i, c]
        return D

    # the wheel-angle sum σ = φ1 + φ2 (for the odometry): σ' = (2/R)(η1 + η2), nothing depends on it
    sigma = np.zeros((10, N))
    rate = 2.0 / nom.plant.R
    for i, (_s, h, before) in enumerate(steps):
        k1 = deriv(X, i, 0, before)
        X2 = X + 0.5 * h * k1
        k2 = deriv(X2, i, 1, before)
        X3 = X + 0.5 * h * k2
        k3 = deriv(X3, i, 1, before)
        X4 = X + h * k3
        k4 = deriv(X4, i, 2, before)
        sigma += h / 6.0 * rate * (X[3] + X[4] + 2.0 * (X2[3] + X2[4]) + 2.0 * (X3[3] + X3[4]) + X4[3] + X4[4])
        X = X + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        if i in j_out and j_out[i] < n_out:
            outs[j_out[i]] = X
    X6 = np.zeros((N, 6, 11))
    X6[:, :5, :5], X6[:, :5, 6:] = np.moveaxis(X[:, :5], -1, 0), np.moveaxis(X[:, 5:], -1, 0)
    X6[:, 5, :5], X6[:, 5, 5], X6[:, 5, 6:] = sigma[:5].T, 1.0, sigma[5:].T
    X = np.moveaxis(X, -1, 0)  # (N, 5, 10)
    outs = np.moveaxis(outs, -1, 0)  # (N, n_out, 5, 10)
    zk = nom.state(t)
    u_k, K = law_jacobian(nom.law, zk, ref.at(t))
    out_t = t[:, None] + dt * np.arange(n_out)[None, :]
    zo = nom.state(out_t)
    C = _control_point_jacobian(zo[2], loop.gains.e, loop.gains.delta)
    refo = ref.at(out_t)
    _, zeta = law_torques(nom.law, zo.reshape(5, -1), ref.at(out_t.ravel()))
    offset = np.stack([zeta[0].reshape(out_t.shape) - refo[0], zeta[1].reshape(out_t.shape) - refo[1]], axis=-1)
    return Linearisation(
        t=t,
        Ts=Ts,
        delay=tau,
        dt=dt,
        Phi=X[:, :, :5],
        Gamma_a=X[:, :, 5:7],
        Gamma_b=X[:, :, 7:9],
        d=X[:, :, 9],
        K=K,
        u=u_k.T,
        out_Phi=outs[..., :5],
        out_Gamma_a=outs[..., 5:7],
        out_Gamma_b=outs[..., 7:9],
        out_d=outs[..., 9],
        Phi6=X6[:, :, :6],
        Gamma_a6=X6[:, :, 6:8],
        Gamma_b6=X6[:, :, 8:10],
        d6=X6[:, :, 10],
        C=C,
        offset=offset,
        nominal=nom,
    )


# -- 3. the prediction --------------------------------------------------------------------------------


@dataclass(frozen=True)
class Prediction:
    """What linear theory predicts for one :class:`Loop`.

    ``error_rms`` [m]: the RMS of |ζ − ζ_d| over the window on the output grid, the deterministic
    part (``error_rms_deterministic``, the steady periodic response to holding the torques) and the
    stochastic part (``error_rms_stochastic``, of the quantisers as white noise; 0 without) combined as
    ``sqrt(det² + sto²)``.  ``spectral_radius``: of the monodromy matrix (the closed loop over one
    period of N samples; < 1: stable), ``spectral_radius_per_sample`` its N-th root (comparable
    with an LTI loop's).  ``torque_max``: the largest |u| the linear loop commands at a sample on
    average [N·m], ``torque_sigma``: the largest standard deviation of a torque at a sample (the
    noise's); ``saturates``: ``torque_max + 3·torque_sigma`` exceeds ``u_max`` — the loop saturates
    (or does so in more than a few samples in a thousand, for Gaussian noise) and the prediction does
    not hold.  ``times``,
    ``error``: the output grid over one period and δζ there (n, 2) [s, m]; ``torques`` (N, 2) the
    torques at the samples, ``deviation`` (N, 5) δz at the samples.  With odometry feedback the
    error parts and ``torque_max`` are the odometry loop's (carried forward from t = 0), while
    ``spectral_radius`` and the arrays are those of the same loop with true-state feedback (the
    odometry's pose error, which nothing corrects, is a marginal mode on top: not included).

    ``rate_error_rms`` [m/s]: the RMS over the window's samples of max_i |η̂_i − η_i|, the wheel-rate
    estimate's error as the controller's output ``velocity_error`` takes it (the co-simulation's
    ``velocity_estimate_error_rms`` is the RMS of that output over the whole run, held between samples:
    over the window it is this; from t = 0 it adds the start-up); ``rate_error_rms_wheels`` the RMS of
    η̂_1 − η_1 and of η̂_2 − η_2.  With true-state feedback both are 0 (the controller reads η itself).

    With jitter (module docstring, 5) ``spectral_radius`` is the square root of the mean-square spectral
    radius over one period (``stable``: below 1), ``times`` are the nominal sampling instants k·Ts of one period,
    ``error`` the mean δζ at the samples, ``torques`` the mean torques and ``deviation`` the mean δz there.
    """

    error_rms: float
    error_rms_deterministic: float
    error_rms_stochastic: float
    spectral_radius: float
    spectral_radius_per_sample: float
    stable: bool
    torque_max: float
    torque_sigma: float
    u_max: float
    saturates: bool
    period: float
    samples_per_period: int
    times: Array = field(repr=False)
    error: Array = field(repr=False)
    torques: Array = field(repr=False)
    deviation: Array = field(repr=False)
    rate_error_rms: float = 0.0
    rate_error_rms_wheels: tuple[float, float] = (0.0, 0.0)

    def error_at(self, t: Array) -> Array:
        """δζ = ζ − ζ_d [m] of the steady periodic response at times ``t`` on the output grid: shape (len(t), 2)."""
        dt = float(self.times[1] - self.times[0]) if self.times.size > 1 else self.period
        phase = np.mod(np.rint((np.asarray(t, dtype=float) - self.times[0]) / dt).astype(np.int64), self.times.size)
        return np.asarray(self.error[phase])


def _monodromy(F: Array) -> tuple[Array, float]:
    """The product F[N-1]···F[0] as (scaled matrix, log of its scale): kept at norm 1 as it is formed."""
    P = np.eye(F.shape[1])
    log_scale = 0.0
    for Fk in F:
        P = Fk @ P
        s = float(np.max(np.abs(P)))
        if s == 0.0:
            return P, -math.inf
        P /= s
        log_scale += math.log(s)
    return P, log_scale


def _torque_noise_variance(lin: Linearisation, F: Array, variance: float) -> tuple[Array, float]:
    """E|δζ|² [m²] at every output point (N, n_out) of white noise of ``variance`` [N²·m²] on each applied torque.

    And the largest standard deviation of an applied torque, K_k·δz_k + ν_k [N·m].

    The DAC's rounding ν_k (uniform over one LSB: variance LSB²/12, independent of the sample before)
    adds to the torque of sample k: ``w_k+1 = F_k w_k + G_k ν_k`` with ``G_k = (Γ_k^b, I)`` (it acts from
    t_k + τ, and over the next interval's first τ as its previous torque).  The periodic Lyapunov
    recursion ``Σ_k+1 = F_k Σ_k F_kᵀ + G_k V G_kᵀ`` from Σ = 0 over two periods (the loop contracts by the
    spectral radius per period, ~1e-41 on the Lissajous figure: the second period is stationary), then at
    the output points ``δζ = C·(M_kj w_k + Γ_kj^b ν_k)`` with ``M_kj = (Φ_kj + Γ_kj^b K_k, Γ_kj^a)``.
    """
    N = F.shape[0]
    G = np.zeros((N, 7, 2))
    G[:, :5] = lin.Gamma_b
    G[:, 5:] = np.eye(2)
    Q = variance * np.einsum("kab,kcb->kac", G, G)
    sigma = np.zeros((7, 7))
    sigmas = np.zeros((N, 7, 7))
    for rep in range(2):
        for k in range(N):
            if rep == 1:
                sigmas[k] = sigma
            sigma = F[k] @ sigma @ F[k].T + Q[k]
    M = np.concatenate([lin.out_Phi + lin.out_Gamma_b @ lin.K[:, None], lin.out_Gamma_a], axis=-1)  # (N, n_out, 5, 7)
    L = lin.C @ M  # (N, n_out, 2, 7)
    Lb = lin.C @ lin.out_Gamma_b  # (N, n_out, 2, 2)
    u_var = np.einsum("kab,kbc,kac->ka", lin.K, sigmas[:, :5, :5], lin.K) + variance
    out = np.einsum("kjab,kbc,kjac->kj", L, sigmas, L) + variance * np.einsum("kjab,kjab->kj", Lb, Lb)
    return out, math.sqrt(float(np.max(u_var)))


def _odometry(
    loop: Loop, lin: Linearisation, start: float, stop: float
) -> tuple[float, float, float, float, tuple[float, float, float]]:
    """Deterministic and stochastic RMS [m] over the window, the largest torque and torque noise, with odometry.

    And the wheel-rate estimate's RMS errors (:func:`_rate_errors`).

    The controller's estimate (``mk_sensors``: heading from the encoders, position by the midpoint
    rule, wheel rates by the backward difference or the least-squares slope over the last W readings)
    is linearised about the estimator run on the nominal motion (the FMU's own ``odometry_update`` on
    the nominal wheel angles), whose deterministic errors (the rate estimate's lag of about (W−1)/2
    samples, the midpoint rule's drift along the track) enter the law through its Jacobian.  The state
    is ``(δx, δy, δθ, δη1, δη2, δσ, r_k-1 … r_k-W+1, δx̂_k-1, δŷ_k-1, δu_k-1)`` (``r`` the deviations of
    the encoders' readings; W = 2 for the backward difference).  The odometry's pose error is not
    corrected by anything (an eigenvalue 1 of the loop, x and y): there is no periodic steady state, so
    the mean and the covariance are carried forward from t = 0 — the robot on the nominal motion, the
    odometry started on its pose, the rate estimate from the nominal's readings before — to the
    window's end.  Encoder quantisation: white noise of variance q²/12 on each reading (q = 2π/counts),
    none at t = 0 (the wheels start at angle 0, a level).
    """
    nom = lin.nominal
    model = loop.model if loop.model is not None else loop.plant
    Rc, dc = model.R, model.d
    c_theta = Rc / (2.0 * dc)
    wide = 2.0 * nom.plant.d / nom.plant.R  # φ2 − φ1 = wide·θ in the plant
    Ts, N = lin.Ts, lin.t.size
    n_out = lin.out_Phi.shape[1]
    # the rate estimate is Σ_i c_i·φ_(k-W+1+i) over the last W readings: the least-squares slope through
    # them (Brown et al.), with W = 2 the backward difference (φ_k − φ_k-1)/Ts
    W = 2 if loop.velocity_estimator == "backward" else loop.velocity_window
    centred = np.arange(W) - 0.5 * (W - 1)
    coef = centred / (Ts * float(np.sum(centred**2)))
    k_end = math.ceil(stop / Ts - 1e-9) + 1
    o = W - 1  # index of k = 0
    ks = np.arange(-o, k_end + 1)
    phase = np.mod(ks, N)
    per = nom.wheels(np.array([nom.t0 + nom.period])) - nom.wheels(np.array([nom.t0]))
    phi = nom.wheels(lin.t[phase]) + per * np.floor_divide(ks, N)  # (2, ks.size): φ* at t_k
    z = nom.state(lin.t[phase])
    # the estimator on the nominal motion, as the FMU runs it
    from fmu_src import mk_sensors

    phi0 = (float(phi[0, o]), float(phi[1, o]))
    odo = mk_sensors.odometry_start(float(z[0, o]), float(z[1, o]), float(z[2, o]), *phi0)
    est = np.zeros((5, ks.size))
    for i in range(o, ks.size):
        if i > o:
            odo = mk_sensors.odometry_update(odo, float(phi[0, i]), float(phi[1, i]), Rc, dc, float(z[2, o]), phi0)
        est[:3, i] = odo.x, odo.y, odo.theta
    for i in range(W):  # the rates from the nominal's readings before t = 0 too: no start-up
        est[3:, o:] += 0.5 * Rc * coef[i] * phi[:, i : i + ks.size - o]
    err = est - z  # ê*_k, from index o (k = 0) on
    err[2] = (err[2] + math.pi) % (2.0 * math.pi) - math.pi
    # the affine map of every step k = 0 .. k_end - 1 in the columns (s_k, n_k [2], 1); s_k = (δp [6],
    # r_k-1 .. r_k-W+1 [2(W-1)], δx̂_k-1, δŷ_k-1, δu_k-1 [2]): ``r`` the deviations of the encoders' readings
    nb = 2 * (W - 1)
    XH, UP = 6 + nb, 8 + nb
    S = 10 + nb
    NZ, ONE = S, S + 2
    cols = S + 3
    n_k = ks.size - o - 1
    idx = np.arange(o, o + n_k)
    p = phase[idx]
    th_prev = np.where(idx > o, est[2, idx - 1], est[2, idx])
    mid = 0.5 * (th_prev + est[2, idx])
    ds = 0.5 * Rc * np.sum(phi[:, idx] - phi[:, idx - 1], axis=0)
    r = np.zeros((n_k, 2, cols))  # r_k = T_phi δp + n
    r[:, :, :6] = [[0, 0, -wide / 2, 0, 0, 0.5], [0, 0, wide / 2, 0, 0, 0.5]]
    r[:, :, NZ : NZ + 2] = np.eye(2)
    past = []  # r_k-1, r_k-2, ...
    for m in range(1, W):
        rm = np.zeros((n_k, 2, cols))
        rm[:, :, 6 + 2 * (m - 1) : 6 + 2 * m] = np.eye(2)
        past.append(rm)
    r_prev = past[0]
    dr = r - r_prev
    th_k = c_theta * (r[:, 1] - r[:, 0])
    th_p = c_theta * (r_prev[:, 1] - r_prev[:, 0])
    travel = 0.5 * Rc * (dr[:, 0] + dr[:, 1])
    turn = 0.5 * (th_p + th_k)
    xh = np.zeros((n_k, cols))
    xh[:, XH] = 1.0
    xh += np.cos(mid)[:, None] * travel - (ds * np.sin(mid))[:, None] * turn
    yh = np.zeros((n_k, cols))
    yh[:, XH + 1] = 1.0
    yh += np.sin(mid)[:, None] * travel + (ds * np.cos(mid))[:, None] * turn
    readings = [*reversed(past), r]  # r_k-W+1 .. r_k
    rate = np.zeros((n_k, 2, cols))
    for c_i, reading in zip(coef, readings, strict=True):
        rate += 0.5 * Rc * c_i * reading
    zhat = np.stack([xh, yh, th_k, rate[:, 0], rate[:, 1]], axis=1)  # δẑ (n_k, 5, cols)
    zhat[:, :, ONE] += err[:, idx].T  # + ê*: the estimate's deviation from z*(t_k)
    du = lin.K[p] @ zhat  # (n_k, 2, cols)
    du_prev = np.zeros((n_k, 2, cols))
    du_prev[:, :, UP : UP + 2] = np.eye(2)
    dp = np.zeros((6, cols))
    dp[:, :6] = np.eye(6)
    nxt = lin.Phi6[p] @ dp + lin.Gamma_a6[p] @ du_prev + lin.Gamma_b6[p] @ du
    nxt[:, :, ONE] += lin.d6[p]
    E = np.concatenate([nxt, r, *past[:-1], xh[:, None], yh[:, None], du], axis=1)  # (n_k, S, cols)
    q = 2.0 * math.pi / loop.encoder_counts if loop.encoder_counts else 0.0
    V = q * q / 12.0 * np.eye(2)
    noise = np.broadcast_to(V, (n_k, 2, 2)).copy()
    noise[0] = 0.0  # none at t = 0: the wheels read 0 exactly
    t_k = Ts * np.arange(n_k)
    inside = np.flatnonzero((t_k + Ts > start) & (t_k < stop))
    means = np.zeros((n_k, S))
    covs = np.zeros((inside.size, S, S))
    mean = np.zeros(S)
    cov = np.zeros((S, S))
    slot = {int(k): j for j, k in enumerate(inside)}
    A, c, Gn = E[:, :, :S], E[:, :, ONE], E[:, :, NZ : NZ + 2]
    Q = Gn @ noise @ np.swapaxes(Gn, 1, 2)
    for k in range(int(inside[-1]) + 1 if inside.size else 0):
        means[k] = mean
        if k in slot:
            covs[slot[k]] = cov
        mean = A[k] @ mean + c[k]
        cov = A[k] @ cov @ A[k].T + Q[k]
    # the rows: δζ = C·(out_Phi δp + out_Γa δu_prev + out_Γb δu + out_d) at the output points of each step
    pk = p[inside]
    out = (
        np.einsum("kjab,bc->kjac", lin.out_Phi[pk], dp[:5])
        + np.einsum("kjab,kbc->kjac", lin.out_Gamma_a[pk], du_prev[inside])
        + np.einsum("kjab,kbc->kjac", lin.out_Gamma_b[pk], du[inside])
    )
    out[:, :, :, ONE] += lin.out_d[pk]
    L = np.einsum("kjab,kjbc->kjac", lin.C[pk], out)  # (n_in, n_out, 2, 15)
    m = np.einsum("kjab,kb->kja", L[..., :S], means[inside]) + L[..., ONE] + lin.offset[pk]
    v = np.einsum("kjab,kbc,kjac->kj", L[..., :S], covs, L[..., :S])
    v += np.einsum("kjab,kbc,kjac->kj", L[..., NZ : NZ + 2], noise[inside], L[..., NZ : NZ + 2])
    tj = t_k[inside, None] + lin.dt * np.arange(n_out)[None, :]
    keep = (tj >= start) & (tj < stop)
    det2 = np.sum(m**2, axis=-1)[keep]
    var = v[keep]
    u_mean = np.einsum("kab,kb->ka", du[inside, :, :S], means[inside]) + du[inside, :, ONE] + lin.u[pk]
    torque_max = float(np.max(np.abs(u_mean)))
    u_var = np.einsum("kab,kbc,kac->ka", du[inside, :, :S], covs, du[inside, :, :S])
    u_var += np.einsum("kab,kbc,kac->ka", du[inside, :, NZ : NZ + 2], noise[inside], du[inside, :, NZ : NZ + 2])
    torque_sigma = math.sqrt(float(np.max(u_var)))
    # the wheel-rate estimate's error η̂_i − η_i at the samples t_k in the window: δη̂ (with the estimator's own
    # error on the nominal, ê*) minus the true deviation δη
    at = np.flatnonzero((t_k >= start - 1e-9 * Ts) & (t_k < stop - 1e-9 * Ts))
    rate_err = zhat[at, 3:5] - dp[None, 3:5]  # (n_at, 2, cols)
    mu = np.einsum("kab,kb->ka", rate_err[..., :S], means[at]) + rate_err[..., ONE]
    cov_at = np.array([covs[slot[int(k)]] for k in at]) if at.size else np.zeros((0, S, S))
    rate_cov = np.einsum("kab,kbc,kdc->kad", rate_err[..., :S], cov_at, rate_err[..., :S])
    rate_cov += np.einsum("kab,kbc,kdc->kad", rate_err[..., NZ : NZ + 2], noise[at], rate_err[..., NZ : NZ + 2])
    rates = _rate_errors(mu, rate_cov)
    return math.sqrt(float(np.mean(det2))), math.sqrt(float(np.mean(var))), torque_max, torque_sigma, rates


def _rate_errors(mu: Array, cov: Array) -> tuple[float, float, float]:
    """RMS over the samples of η̂_1 − η_1, η̂_2 − η_2 and max_i |η̂_i − η_i| [m/s], of means (n, 2), covariances (n, 2, 2).

    The wheels' own are exact in the linear model (mean square = μ² + σ²).  The largest of the two, as the
    controller's ``velocity_error`` output takes it, is not a function of the moments alone: its mean square
    E[max(a², b²)] is taken for a Gaussian (a, b) by a 2-D Gauss–Hermite rule of 20 × 20 points (exact
    where the noise is negligible; for the encoders' rounding, a sum of uniform variables, an approximation).
    """
    if mu.shape[0] == 0:
        return math.nan, math.nan, math.nan
    per_wheel = np.mean(mu**2 + np.einsum("kii->ki", cov), axis=0)
    x, w = np.polynomial.hermite_e.hermegauss(20)  # ∫ f(x) exp(-x²/2) dx
    w = w / math.sqrt(2.0 * math.pi)
    # a = μ + Lξ with L the Cholesky factor of the covariance (regularised where it is singular)
    scale = max(float(np.max(np.abs(cov))), 1e-300)
    L = np.linalg.cholesky(cov + 1e-14 * scale * np.eye(2))
    xi = np.stack(np.meshgrid(x, x, indexing="ij"), axis=-1).reshape(-1, 2)  # (400, 2)
    ww = np.outer(w, w).ravel()
    pts = mu[:, None, :] + np.einsum("kab,pb->kpa", L, xi)  # (n, 400, 2)
    largest = np.einsum("kp,p->k", np.max(pts**2, axis=-1), ww)
    return math.sqrt(float(per_wheel[0])), math.sqrt(float(per_wheel[1])), math.sqrt(float(np.mean(largest)))


def predict(loop: Loop) -> Prediction:
    """The predicted tracking error, stability and largest torque of ``loop`` (module docstring, 3)."""
    ref = loop.reference
    window = loop.window if loop.window is not None else (ref.period, 2.0 * ref.period)
    start, stop = window
    if not (0.0 <= start < stop <= ref.end):
        raise ValueError(
            f"window = {start!r}:{stop!r} is not allowed: the reference {ref.name} is periodic on [0, {ref.end}) s"
        )
    if loop.feedback == "odometry" and loop.dac_lsb > 0.0:
        raise ValueError("odometry feedback with a DAC is not modelled yet")
    if loop.jitter > 0.0:
        return _jitter(loop, start, stop)
    lin = linearise(loop)
    F, g = lin.closed_loop()
    N = F.shape[0]
    P, log_scale = _monodromy(F)
    eig = np.abs(np.linalg.eigvals(P))
    log_rho = log_scale + math.log(float(np.max(eig))) if np.max(eig) > 0.0 else -math.inf
    rho = math.exp(log_rho) if log_rho < 700.0 else math.inf
    per_sample = math.exp(log_rho / N) if log_rho > -math.inf else 0.0
    stable = log_rho < 0.0
    times = (lin.t[:, None] + lin.dt * np.arange(lin.out_Phi.shape[1])[None, :]).ravel()
    if not stable:
        nan = math.nan
        return Prediction(nan, nan, 0.0, rho, per_sample, False, nan, nan, loop.u_max, False, ref.period, N, times,
                          np.full((times.size, 2), nan), np.full((N, 2), nan), np.full((N, 5), nan))  # fmt: skip
    # the response from w_0 = 0 over one period, then the periodic steady state w_0 = (I - Ψ)^-1 w_N
    w: Array = np.zeros(7)
    for k in range(N):
        w = F[k] @ w + g[k]
    psi = P * math.exp(log_scale) if log_scale > -700.0 else np.zeros_like(P)
    w0 = np.linalg.solve(np.eye(7) - psi, w)
    W = np.zeros((N, 7))
    w = w0
    for k in range(N):
        W[k] = w
        w = F[k] @ w + g[k]
    dz, du_prev = W[:, :5], W[:, 5:]
    du = np.einsum("kij,kj->ki", lin.K, dz)
    dz_out = (
        np.einsum("kjab,kb->kja", lin.out_Phi, dz)
        + np.einsum("kjab,kb->kja", lin.out_Gamma_a, du_prev)
        + np.einsum("kjab,kb->kja", lin.out_Gamma_b, du)
        + lin.out_d
    )
    dzeta = np.einsum("kjab,kjb->kja", lin.C, dz_out) + lin.offset
    err2 = np.sum(dzeta**2, axis=-1).ravel()
    torques = lin.u + du
    # the rows of the window, as the co-simulation records them (t = i·dt), at their phase in the period
    dt = lin.dt
    rows = np.arange(math.floor(start / dt) - 1, math.ceil(stop / dt) + 2)
    rows = rows[(rows * dt >= start) & (rows * dt < stop)]
    phase = np.mod(rows - round(lin.nominal.t0 / dt), err2.size)
    if phase.size == 0:
        raise ValueError(f"window = {start!r}:{stop!r} holds no point of the output grid (dt = {dt!r} s)")
    deterministic = math.sqrt(float(np.mean(err2[phase])))
    stochastic = 0.0
    rates = (0.0, 0.0, 0.0)  # per wheel, and the max over wheels: only an estimator has an error
    if loop.feedback == "odometry":
        deterministic, stochastic, torque_max, torque_sigma, rates = _odometry(loop, lin, start, stop)
    else:
        torque_sigma = 0.0
        if loop.dac_lsb > 0.0:
            var, torque_sigma = _torque_noise_variance(lin, F, loop.dac_lsb**2 / 12.0)
            stochastic = math.sqrt(float(np.mean(var.ravel()[phase])))
        torque_max = float(np.max(np.abs(torques)))
    return Prediction(
        error_rms=math.hypot(deterministic, stochastic),
        error_rms_deterministic=deterministic,
        error_rms_stochastic=stochastic,
        spectral_radius=rho,
        spectral_radius_per_sample=per_sample,
        stable=True,
        torque_max=torque_max,
        torque_sigma=torque_sigma,
        u_max=loop.u_max,
        saturates=torque_max + 3.0 * torque_sigma > loop.u_max,
        period=ref.period,
        samples_per_period=N,
        times=times,
        error=dzeta.reshape(-1, 2),
        torques=torques,
        deviation=dz,
        rate_error_rms=rates[2],
        rate_error_rms_wheels=(rates[0], rates[1]),
    )


# -- 5. jitter: a Markov jump linear system over the sampling instants ------------------------------


def _jitter_modes(loop: Loop) -> tuple[Array, Array]:
    """The jitter's discrete values c_a [s] and probabilities p_a: ``linear.Timing.sampling_jitter``'s midpoint bins."""
    from .linear import Timing

    timing = Timing.sampling_jitter(loop.Ts, loop.jitter, loop.delay, loop.jitter_distribution, loop.jitter_points)
    return np.array([m.sample for m in timing.modes]), np.array([m.probability for m in timing.modes])


def _rk4_pieces(
    nom: Nominal, B: Array, t_start: Array, pieces: Sequence[tuple[Array, int, int]], ncols: int, ubase: Array
) -> tuple[Array, Array, Array]:
    """The variational equations along the nominal for a batch of S systems, by classical RK4, torques held.

    ``dX/ds = A(s)·X + B·[… I at the piece's input columns … | u_base − u*(s)]`` from ``X = [I | 0]``
    (the first 5 columns δz, the last the forcing of holding ``u_base`` instead of u*(s)).  ``pieces``:
    ``(lengths (S,), steps, first input column)`` in order.  Returns X at every node (S, n_nodes, 5,
    ncols), the node times (S, n_nodes) and the trapezoid weights of the nodes (S, n_nodes) [s].
    """
    S = t_start.size
    X = np.zeros((S, 5, ncols))
    X[:, :, :5] = np.eye(5)
    nodes, times, weights = [X], [t_start.copy()], [np.zeros(S)]
    t = t_start.copy()
    for lengths, m, col in pieces:
        if m == 0:
            continue
        h = lengths / m
        for _ in range(m):
            stages = np.stack([t, t + 0.5 * h, t + h], axis=-1)  # (S, 3)
            z = nom.state(stages)  # (5, S, 3)
            A = plant_jacobian(z, nom.plant)  # (S, 3, 5, 5)
            u_s, _ = law_torques(nom.law, z.reshape(5, -1), nom.reference.at(stages.ravel()))
            force = np.einsum("ij,sjc->sic", B, ubase[:, :, None] - u_s.reshape(2, S, 3).transpose(1, 0, 2))

            def deriv(Xc: Array, c: int, A: Array = A, force: Array = force, col: int = col) -> Array:
                D = A[:, c] @ Xc
                D[:, :, col : col + 2] += B
                D[:, :, -1] += force[:, :, c]
                return D

            hh = h[:, None, None]
            k1 = deriv(X, 0)
            k2 = deriv(X + 0.5 * hh * k1, 1)
            k3 = deriv(X + 0.5 * hh * k2, 1)
            k4 = deriv(X + hh * k3, 2)
            X = X + hh / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            weights[-1] = weights[-1] + 0.5 * h
            t = t + h
            nodes.append(X)
            times.append(t.copy())
            weights.append(0.5 * h)
    return np.stack(nodes, axis=1), np.stack(times, axis=1), np.stack(weights, axis=1)


def _control_rows(nom: Nominal, loop: Loop, X: Array, times: Array, head: Array | None) -> Array:
    """δζ = C(s)·δz(s) + (ζ* − ζ_d)(s) at the nodes as a linear map of the step's vector: (S, n_nodes, 2, 8).

    ``X`` (S, n_nodes, 5, ncols) from :func:`_rk4_pieces`; ``head`` (S, 10, 8): how the columns of X
    depend on the step's vector (None: X's columns are that vector's already, ncols = 8).
    """
    shape = times.shape
    z = nom.state(times)  # (5, S, n_nodes)
    C = _control_point_jacobian(z[2], loop.gains.e, loop.gains.delta)  # (S, n_nodes, 2, 5)
    ref = nom.reference.at(times.ravel())
    _, zeta = law_torques(nom.law, z.reshape(5, -1), ref)
    offset = (zeta - np.array(ref[:2])).reshape(2, *shape)
    M = X if head is None else np.einsum("snic,scj->snij", X, head)
    L = C @ M
    L[..., -1] += np.moveaxis(offset, 0, -1)
    return L


def _jitter(loop: Loop, start: float, stop: float) -> Prediction:
    """The loop with sampling jitter (module docstring, 5): the stationary mean square of the MJLS over the window."""
    ref = loop.reference
    Ts, tau = loop.Ts, loop.delay
    N = _count("the sample period Ts", ref.period, Ts)
    model = loop.model if loop.model is not None else loop.plant
    nom = nominal(ref, loop.plant, model, loop.gains)
    B = input_matrix(nom.plant)
    c, p = _jitter_modes(loop)
    n = c.size
    grid = nom.t0 + Ts * np.arange(N)  # the nominal instants k·Ts of one period
    # heads: from t_k^a = grid_k + c_a to grid_k+1, the previous torque until t_k^a + τ (columns v), then
    # this sample's (columns δu); the step's vector ŵ = (δz_k, v_k, 1), v_k = u_k-1 − u*(t_k^a)
    ta = (grid[:, None] + c[None, :]).ravel()  # (N·n,) k-major
    u_a, K_a = law_jacobian(nom.law, nom.state(ta), ref.at(ta))  # (2, S), (S, 2, 5)
    u_grid = nom.torque(grid)
    u_grid_next = np.roll(u_grid, -1, axis=1)  # u*(grid_k+1), periodic
    m1 = math.ceil(tau / loop.h_int - 1e-9) if tau > 0.0 else 0
    m2 = max(1, math.ceil((Ts - tau) / loop.h_int - 1e-9))
    S = N * n
    lengths2 = np.broadcast_to(Ts - tau - c[None, :], (N, n)).ravel().copy()  # Ts − c_a − τ
    lengths1 = np.full(S, tau)
    # X's columns (δz, v, δu, 1) from ŵ: δu = K_a δz
    col = np.zeros((S, 10, 8))
    col[:, :5, :5] = np.eye(5)
    col[:, 5:7, 5:7] = np.eye(2)
    col[:, 7:9, :5] = K_a
    col[:, 9, 7] = 1.0
    H: Array = np.zeros((S, 8, 8))  # ŵ -> h = (δz(grid_k+1), u_k − u*(grid_k+1), 1)
    H[:, 5:7, :5] = K_a
    H[:, 5:7, 7] = u_a.T - np.repeat(u_grid_next.T, n, axis=0)
    H[:, 7, 7] = 1.0
    nh = m1 + m2 + 1 if m1 else m2 + 1
    Lh: Array = np.zeros((S, nh, 2, 8))
    wh: Array = np.zeros((S, nh))
    chunk = 4096  # systems integrated at once (memory: some 2 kB per node and system)
    for lo in range(0, S, chunk):
        sl = slice(lo, min(S, lo + chunk))
        X, th, w = _rk4_pieces(nom, B, ta[sl], [(lengths1[sl], m1, 5), (lengths2[sl], m2, 7)], 10, u_a.T[sl])
        H[sl, :5] = X[:, -1] @ col[sl]
        Lh[sl] = _control_rows(nom, loop, X, th, col[sl])
        wh[sl] = w
    # tails: from grid_k (as grid_k+1 of the step before) to grid_k + c_b, this sample's torque held
    tb = np.repeat(grid, n)  # the tail of mode b from grid_k
    mt = math.ceil(float(np.max(c)) / loop.h_int - 1e-9) if np.max(c) > 0.0 else 0
    u_b = nom.torque((grid[:, None] + c[None, :]).ravel())  # u*(t_k^b)
    u_base = np.repeat(u_grid.T, n, axis=0)
    lengths_t = np.tile(c, N)
    T: Array = np.zeros((S, 8, 8))  # h -> ŵ of the next step: (δz, v = u_k − u*(t^b), 1)
    T[:, 5:7, 5:7] = np.eye(2)
    T[:, 5:7, 7] = u_base - u_b.T
    T[:, 7, 7] = 1.0
    Lt: Array = np.zeros((S, mt + 1, 2, 8))
    wt: Array = np.zeros((S, mt + 1))
    for lo in range(0, S, chunk):
        sl = slice(lo, min(S, lo + chunk))
        X, tt, w = _rk4_pieces(nom, B, tb[sl], [(lengths_t[sl], mt, 5)], 8, u_base[sl])
        T[sl, :5] = X[:, -1]
        Lt[sl] = _control_rows(nom, loop, X, tt, None)  # the tail's nodes, its start the head's end
        wt[sl] = w
    H = H.reshape(N, n, 8, 8)
    T = T.reshape(N, n, 8, 8)
    # the second moment M^a_k = E[ŵ ŵᵀ; j_k = a], from the jitter-free deterministic start; periods until stationary
    pT = p[:, None, None] * T
    HT, TT = np.swapaxes(H, -1, -2), np.swapaxes(T, -1, -2)
    # two recursions at once: [0] the affine one from the nominal; [1] the homogeneous one (ŵ's last
    # coordinate 0: the forcing left out) from p_a·I, a power iteration of the mean-square operator over
    # one period, renormalised each period: its growth per period is the loop's mean-square spectral radius
    M = np.zeros((2, n, 8, 8))
    M[0, :, 7, 7] = p
    M[1, :, :7, :7] = p[:, None, None] * np.eye(7)
    Ms = np.zeros((N, n, 8, 8))
    Ss = np.zeros((N, 8, 8))
    previous, growth, total = None, math.inf, 0.0
    periods = max(12, math.ceil(5000 / N))  # at least some 5000 samples for the power iteration
    with np.errstate(over="ignore", invalid="ignore"):  # an unstable loop's moments overflow: then it stops
        for period in range(periods):
            for k in range(N):
                Ms[k] = M[0]
                Sk = np.sum(H[k] @ M @ HT[k], axis=1)  # (2, 8, 8)
                Ss[k] = Sk[0]
                kn = k + 1 if k + 1 < N else 0
                M = pT[kn] @ Sk[:, None] @ TT[kn]
            size = float(np.trace(np.sum(M[1], axis=0)))
            growth = size if math.isfinite(size) else math.inf
            if size > 0.0 and math.isfinite(size):
                M[1] /= size
            total = float(np.sum(M[0]))
            settled = (period + 1) * N >= 5000  # the power iteration's transient is over
            if not math.isfinite(total) or (settled and growth >= 1.0):
                break  # not mean-square stable
            if settled and previous is not None and abs(total - previous) <= 1e-12 * abs(total):
                break  # stationary
            previous = total
    stationary = math.isfinite(total) and growth < 1.0
    ms_rho = math.sqrt(growth) if math.isfinite(growth) else math.inf
    ms_per_sample = ms_rho ** (1.0 / N) if ms_rho > 0.0 else 0.0
    if not stationary:
        nan = math.nan
        return Prediction(nan, nan, nan, ms_rho, ms_per_sample, False, nan, nan, loop.u_max, False, ref.period, N,
                          grid, np.full((N, 2), nan), np.full((N, 2), nan), np.full((N, 5), nan))  # fmt: skip
    Lh = Lh.reshape(N, n, *Lh.shape[1:])  # (N, n, nh, 2, 8)
    wh = wh.reshape(N, n, -1)
    Lt = Lt.reshape(N, n, *Lt.shape[1:])  # tails by the phase of their start grid_k
    wt = wt.reshape(N, n, -1)
    nxt = np.roll(np.arange(N), -1)
    # per step k: E ∫|δζ|² dt over the head (mode a) and over the tail that follows (phase k+1, mode b)
    # the mean square splits into the conditional means' (given the sampling instants of the step) and the
    # state's spread about them (carried from the earlier instants): E|δζ|² = |E[δζ | a]|² + tr(L Cov(ŵ | a) Lᵀ)
    ms_head = np.einsum("kanij,kajl,kanil,kan->k", Lh, Ms, Lh, wh, optimize=True)
    ms_tail = np.einsum("kbnij,kjl,kbnil,kbn,b->k", Lt[nxt], Ss, Lt[nxt], wt[nxt], p, optimize=True)
    mean_head = np.einsum("kanij,kaj->kani", Lh, Ms[:, :, :, 7], optimize=True) / p[None, :, None, None]
    mean_tail = np.einsum("kbnij,kj->kbni", Lt[nxt], Ss[:, :, 7], optimize=True)
    det_head = np.einsum("kani,kani,kan,a->k", mean_head, mean_head, wh, p, optimize=True)
    det_tail = np.einsum("kbni,kbni,kbn,b->k", mean_tail, mean_tail, wt[nxt], p, optimize=True)
    ks = np.arange(math.ceil(start / Ts - 1e-9), math.ceil(stop / Ts - 1e-9))
    phase = np.mod(ks - round(nom.t0 / Ts), N)
    span = ks.size * Ts
    total2 = float(np.sum((ms_head + ms_tail)[phase])) / span
    det2 = float(np.sum((det_head + det_tail)[phase])) / span
    # the torques at the samples: mean and spread per mode
    u_mean = u_a.T.reshape(N, n, 2) + np.einsum("kaij,kaj->kai", K_a.reshape(N, n, 2, 5), Ms[:, :, :5, 7]) / p[:, None]
    Ku = K_a.reshape(N, n, 2, 5)
    second = np.einsum("kaij,kajl,kail->kai", Ku, Ms[:, :, :5, :5], Ku) / p[:, None]
    u_var = second - (u_mean - u_a.T.reshape(N, n, 2)) ** 2
    torque_max = float(np.max(np.abs(u_mean)))
    torque_sigma = math.sqrt(max(0.0, float(np.max(u_var))))
    deterministic = math.sqrt(max(det2, 0.0))
    stochastic = math.sqrt(max(total2 - det2, 0.0))
    mean_dev = np.einsum("kai->ki", Ms[:, :, :5, 7])
    return Prediction(
        error_rms=math.sqrt(max(total2, 0.0)),
        error_rms_deterministic=deterministic,
        error_rms_stochastic=stochastic,
        spectral_radius=ms_rho,
        spectral_radius_per_sample=ms_per_sample,
        stable=True,
        torque_max=torque_max,
        torque_sigma=torque_sigma,
        u_max=loop.u_max,
        saturates=torque_max + 3.0 * torque_sigma > loop.u_max,
        period=ref.period,
        samples_per_period=N,
        times=grid,
        error=np.einsum("kai,a->ki", mean_head[:, :, 0], p),
        torques=np.einsum("kai,a->ki", u_mean, p),
        deviation=mean_dev,
    )
