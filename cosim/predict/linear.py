"""Stationary statistics of a linear sampled-data loop with delay and jitter (Jitterbug's method).

The loop: a continuous linear plant

    dx = (A x + B u + E r) dt + dW,        E[dW dW'] = R1c dt,

whose input ``u`` is held between the instants it changes (a zero-order hold), a
deterministic forcing ``r(t)`` generated inside each period by ``dr = S_r r dt`` from a
known value ``r_k`` at the period's start (``S_r = 0``: held constant; a nilpotent
``S_r``: a polynomial in time; a rotation: a sinusoid), and a discrete linear controller

    y_k = Cy x(kh + s_k) + v_k,                      E[v v'] = R2,
    u_k = Cc xc_k + Dc y_k + Dr r(kh + s_k) + d_k,   E[d d'] = Ru,
    xc_{k+1} = Ac xc_k + Bc y_k,

that samples at ``kh + s_k`` and whose output takes effect at ``kh + a_k`` (``d`` whole
samples later when the delay is longer than a period).  The timing ``(s_k, a_k)`` is drawn
each period, independently, from a discrete distribution: the loop is then a Markov jump
linear system with i.i.d. modes (Jitterbug's random delays; Lincoln & Cervin, "Jitterbug:
a tool for analysis of real-time control performance", CDC 2002; Cervin, Henriksson,
Lincoln, Eker, Årzén, "How does control timing affect performance?", IEEE Control Systems
Magazine 23(3), 2003).

How it is computed:

1. Each piece of a period between two events (start, sample, actuation, end) is sampled
   exactly: the transition matrix ``expm(F T)`` of the held system ``ξ = [x; u; r]`` and the
   noise integrals ``∫ e^{Fs} R e^{F's} ds`` and ``∫∫`` by one block matrix exponential
   (C. F. Van Loan, "Computing integrals involving the matrix exponential", IEEE TAC 23(3),
   1978, Theorem 1).
2. The pieces of a period, with the events between them, compose to one map per mode,
   ``z_{k+1} = Φ_i z_k + Γ_i r_k + H_i e_k + w_i``, on the state at the period's start
   ``z = [x; u acting; inputs computed, not yet acting; xc]`` (delay by state augmentation).
3. The stationary second moment solves the coupled Lyapunov equation
   ``Σ = Σ_i p_i (Φ_i Σ Φ_i' + H_i Re H_i' + W_i)`` as one linear system for the stacked
   moments (one mode: a discrete Lyapunov equation, for more than 12 states by
   :func:`scipy.linalg.solve_discrete_lyapunov`).  The loop is mean-square stable iff the
   spectral radius of ``Σ ↦ Σ_i p_i Φ_i Σ Φ_i'`` is below 1 (for one mode it is ``ρ(Φ)²``).
   A loop periodic in samples (a cycle of ``N`` plants and controllers, as a loop linearised
   along a periodic reference) has a periodic solution: the same over the cycle's product.
4. The time average over the period of ``E[ξ ξ']`` (intersample included) follows by one more
   Van Loan integral per piece; any quadratic output of ``[x; u]`` (the cost
   ``E[x'Q1x + 2x'Q12u + u'Q2u]``, the RMS of ``y = C x``) is a trace against it.

The deterministic forcing (a periodic sequence ``r_0 … r_{N-1}``) and the noise are solved
separately: the state is the sum of a part driven by the forcing (random only through the
jitter) and a part driven by the noise, whose mean is zero whatever the timing, so the two are
uncorrelated, their second moments add and an RMS splits into a deterministic and a stochastic
part with ``rms² = deterministic² + stochastic²`` (tested: the Monte-Carlo cases run both
together).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import scipy.linalg

from ..errors import ConfigError

__all__ = [
    "Controller",
    "Forcing",
    "Plant",
    "Prediction",
    "RmsParts",
    "SampledPiece",
    "Timing",
    "TimingMode",
    "double_integrator",
    "double_integrator_loop",
    "double_integrator_tracking",
    "pd_controller",
    "predict",
    "sample_piece",
    "van_loan",
]

Array = np.ndarray
#: What the records take for a matrix: anything ``np.array(value, dtype=float)`` reads; each is stored as
#: a read-only float array of the documented shape.
ArrayLike = Any

_TIME_TOL = 1e-12  # relative to the period: event offsets this close count as one instant


def _array(name: str, value: object) -> Array:
    """``value`` as a float array, or a ConfigError naming ``name`` (not numbers, or ragged)."""
    try:
        return np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(f"{name}: {value!r} is not a matrix of numbers", parameter=name, value=value) from None


def _number(name: str, value: object) -> float:
    """``value`` as a float (not a bool), or a ConfigError naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ConfigError(f"{name} = {value!r}: it must be a number", parameter=name, value=value)
    return float(value)


def _matrix(name: str, value: object, shape: tuple[int, int]) -> Array:
    """``value`` as a finite float matrix of ``shape``, or a ConfigError naming ``name``."""
    a = _array(name, value)
    if a.ndim == 1 and shape[1] == 1 and a.shape == (shape[0],):
        a = a.reshape(shape)
    if a.ndim == 1 and shape[0] == 1 and a.shape == (shape[1],):
        a = a.reshape(shape)
    if a.ndim == 0 and shape == (1, 1):
        a = a.reshape(shape)
    if a.shape != shape:
        raise ConfigError(f"{name}: shape {a.shape}, it must be {shape}", parameter=name, value=value)
    if not np.isfinite(a).all():
        raise ConfigError(f"{name}: it must be finite", parameter=name, value=value)
    return a


def _columns(value: object) -> int:
    """The number of columns of ``value`` read as a matrix (a vector: a row)."""
    return int(np.atleast_2d(_array("Dr", value)).shape[1])


def _covariance(name: str, value: object, size: int) -> Array:
    """``value`` as a symmetric positive semidefinite matrix of ``size``, or a ConfigError."""
    if value is None:
        return np.zeros((size, size))
    a = _matrix(name, value, (size, size))
    if not a.any():
        return a
    scale = float(np.abs(a).max())
    if float(np.abs(a - a.T).max()) > 1e-12 * scale:
        raise ConfigError(f"{name}: it must be symmetric", parameter=name, value=value)
    diagonal = np.diag(a)
    if not np.count_nonzero(a - np.diag(diagonal)):
        smallest = float(diagonal.min())
    else:
        smallest = float(np.linalg.eigvalsh(a).min())
    if smallest < -1e-12 * scale:
        raise ConfigError(f"{name}: it must be positive semidefinite", parameter=name, value=value)
    return (a + a.T) / 2.0


@dataclass(frozen=True, eq=False)  # arrays: compared by identity
class Plant:
    """A continuous linear plant with held input, process noise and a quadratic cost.

    Parameters
    ----------
    A : array_like, (n, n)
        State matrix [1/s].
    B : array_like, (n, m)
        Input matrix [state unit / (input unit · s)].
    R1c : array_like, (n, n), optional
        Incremental covariance of the process noise, ``E[dW dW'] = R1c dt``
        [state unit² / s] (a white noise of two-sided spectral density ``R1c``).  Default 0.
    Q1 : array_like, (n, n), optional
        Weight of the state in the cost (time-averaged ``x'Q1x + 2x'Q12u + u'Q2u``). Default 0.
    Q12 : array_like, (n, m), optional
        Cross weight in the cost. Default 0.
    Q2 : array_like, (m, m), optional
        Weight of the input in the cost. Default 0.
    E : array_like, (n, p), optional
        How the deterministic forcing ``r`` enters, ``dx = (… + E r) dt``. Default: none (p = 0).
    S_r : array_like, (p, p), optional
        The forcing's own dynamics inside a period, ``dr = S_r r dt`` [1/s]. Default 0 (held).
    """

    A: ArrayLike
    B: ArrayLike
    R1c: ArrayLike = None
    Q1: ArrayLike = None
    Q12: ArrayLike = None
    Q2: ArrayLike = None
    E: ArrayLike = None
    S_r: ArrayLike = None

    def __post_init__(self) -> None:
        a = np.atleast_2d(_array("A", self.A))
        n = a.shape[0]
        A = _matrix("A", self.A, (n, n))
        b = _array("B", self.B)
        m = 1 if b.ndim < 2 else b.shape[1]
        if b.ndim == 2 and b.shape[0] != n:
            raise ConfigError(f"B: shape {b.shape}, it must be ({n}, m): a row per state", parameter="B", value=self.B)
        B = _matrix("B", self.B, (n, m))
        p = 0 if self.E is None else (1 if np.ndim(self.E) < 2 else np.shape(self.E)[1])
        values = {
            "A": A,
            "B": B,
            "R1c": _covariance("R1c", self.R1c, n),
            "Q1": _covariance("Q1", self.Q1, n),
            "Q12": _matrix("Q12", np.zeros((n, m)) if self.Q12 is None else self.Q12, (n, m)),
            "Q2": _covariance("Q2", self.Q2, m),
            "E": _matrix("E", np.zeros((n, 0)) if self.E is None else self.E, (n, p)),
            "S_r": _matrix("S_r", np.zeros((p, p)) if self.S_r is None else self.S_r, (p, p)),
        }
        for name, value in values.items():
            value.setflags(write=False)
            object.__setattr__(self, name, value)

    @property
    def n(self) -> int:
        """Number of states."""
        return int(self.A.shape[0])

    @property
    def m(self) -> int:
        """Number of (held) inputs."""
        return int(self.B.shape[1])

    @property
    def p(self) -> int:
        """Size of the deterministic forcing ``r``."""
        return int(self.E.shape[1]) if self.E is not None else 0

    def held(self) -> tuple[Array, Array]:
        """``F`` and the noise ``R`` of the held system ``ξ = [x; u; r]``: ``dξ = F ξ dt + dW̃``."""
        n, m, p = self.n, self.m, self.p
        F = np.zeros((n + m + p, n + m + p))
        F[:n, :n], F[:n, n : n + m], F[:n, n + m :] = self.A, self.B, self.E
        F[n + m :, n + m :] = self.S_r
        R = np.zeros_like(F)
        R[:n, :n] = self.R1c
        return F, R

    def cost_weight(self) -> Array:
        """The cost's weight on ``[x; u]``: ``[[Q1, Q12], [Q12', Q2]]``."""
        return np.block([[self.Q1, self.Q12], [self.Q12.T, self.Q2]])


@dataclass(frozen=True, eq=False)  # arrays: compared by identity
class Controller:
    """A discrete linear controller: ``u_k = Cc xc_k + Dc y_k + d_k``, ``xc_{k+1} = Ac xc_k + Bc y_k``.

    The measurement is ``y_k = Cy x(t_s) + v_k`` at the sampling instant ``t_s``.

    Parameters
    ----------
    Cy : array_like, (ny, n)
        What the controller measures of the plant's state.
    Dc : array_like, (m, ny)
        Direct feedthrough from the measurement to the input.
    Ac, Bc, Cc : array_like, optional
        The controller's own state (``nc``; default none: a static law), shapes
        ``(nc, nc)``, ``(nc, ny)``, ``(m, nc)``.
    R2 : array_like, (ny, ny), optional
        Covariance of the measurement noise ``v_k`` (white, per sample) [measurement unit²]. Default 0.
    Ru : array_like, (m, m), optional
        Covariance of the noise ``d_k`` added to each computed input (e.g. a DAC's
        quantisation, LSB²/12) [input unit²]. Default 0.
    Dr : array_like, (m, p), optional
        Feedforward of the plant's forcing state at the sampling instant, ``u_k += Dr r(t_s)``
        (e.g. the reference's acceleration in the law (10)). Default none.
    """

    Cy: ArrayLike
    Dc: ArrayLike
    Ac: ArrayLike = None
    Bc: ArrayLike = None
    Cc: ArrayLike = None
    R2: ArrayLike = None
    Ru: ArrayLike = None
    Dr: ArrayLike = None

    def __post_init__(self) -> None:
        cy = np.atleast_2d(_array("Cy", self.Cy))
        ny, n = cy.shape
        dc = np.atleast_2d(_array("Dc", self.Dc))
        m = dc.shape[0]
        nc = 0 if self.Ac is None else np.atleast_2d(_array("Ac", self.Ac)).shape[0]
        values = {
            "Cy": _matrix("Cy", cy, (ny, n)),
            "Dc": _matrix("Dc", dc, (m, ny)),
            "Ac": _matrix("Ac", np.zeros((0, 0)) if self.Ac is None else self.Ac, (nc, nc)),
            "Bc": _matrix("Bc", np.zeros((nc, ny)) if self.Bc is None else self.Bc, (nc, ny)),
            "Cc": _matrix("Cc", np.zeros((m, nc)) if self.Cc is None else self.Cc, (m, nc)),
            "R2": _covariance("R2", self.R2, ny),
            "Ru": _covariance("Ru", self.Ru, m),
            "Dr": np.zeros((m, 0)) if self.Dr is None else _matrix("Dr", self.Dr, (m, _columns(self.Dr))),
        }
        for name, value in values.items():
            value.setflags(write=False)
            object.__setattr__(self, name, value)

    @property
    def nc(self) -> int:
        """Number of the controller's states."""
        return int(self.Ac.shape[0]) if self.Ac is not None else 0


class TimingMode(NamedTuple):
    """One outcome of a period's timing: probability, sampling offset and actuation offset [s]."""

    probability: float
    sample: float
    actuation: float


@dataclass(frozen=True)
class Timing:
    """When the controller samples and when its output takes effect, each period.

    Parameters
    ----------
    h : float
        The period [s] (the controller's Ts).
    modes : sequence of TimingMode
        The outcomes, drawn independently each period: ``(probability, sample, actuation)``
        with ``0 <= sample, actuation <= h`` [s] offsets from the period's start ``kh``.  The
        probabilities sum to 1.  One mode: a periodic loop.
    whole_samples : int, optional
        ``d >= 0``: the input computed in period ``k`` takes effect in period ``k + d``, at the
        actuation offset drawn for that period; with ``d = 0``, ``actuation >= sample``; with
        ``d > 0``, one sampling offset for all modes (the delay of each input is then
        ``d h + actuation - sample``, i.i.d.).  Default 0.

    Use :meth:`delay` and :meth:`delays` for the common cases.
    """

    h: float
    modes: tuple[TimingMode, ...]
    whole_samples: int = 0

    def __post_init__(self) -> None:
        h = _number("h", self.h)
        if not (math.isfinite(h) and h > 0.0):
            raise ConfigError(f"h = {self.h!r}: it must be a finite number > 0 [s]", parameter="h", value=self.h)
        if isinstance(self.whole_samples, bool) or not isinstance(self.whole_samples, int) or self.whole_samples < 0:
            raise ConfigError(
                f"whole_samples = {self.whole_samples!r}: it must be an integer >= 0",
                parameter="whole_samples",
                value=self.whole_samples,
            )
        try:
            modes = tuple(TimingMode(*(_number("modes", v) for v in mode)) for mode in self.modes)
        except TypeError:
            raise ConfigError(
                f"modes = {self.modes!r}: (probability, sample, actuation) triples", parameter="modes", value=self.modes
            ) from None
        if not modes:
            raise ConfigError("modes: at least one timing mode", parameter="modes", value=self.modes)
        for p, s, a in modes:
            if not (math.isfinite(p) and 0.0 < p <= 1.0):
                raise ConfigError(f"probability {p!r}: it must be in (0, 1]", parameter="modes", value=self.modes)
            for what, t in (("sample", s), ("actuation", a)):
                if not (math.isfinite(t) and -_TIME_TOL * h <= t <= h * (1 + _TIME_TOL)):
                    raise ConfigError(
                        f"{what} offset {t!r} s: it must be in [0, h] = [0, {h!r}]", parameter="modes", value=self.modes
                    )
            if self.whole_samples == 0 and a < s - _TIME_TOL * h:
                raise ConfigError(
                    f"actuation offset {a!r} s before the sample {s!r} s with no whole-sample delay",
                    parameter="modes",
                    value=self.modes,
                )
        if self.whole_samples > 0 and len({mode.sample for mode in modes}) > 1:
            # the input released in period k was sampled in period k - d: its delay would depend on that
            # period's mode too (a Markov chain over d + 1 periods' modes), which this model does not hold
            raise ConfigError(
                f"sampling offsets {sorted({mode.sample for mode in modes})!r} s vary with a delay of "
                f"{self.whole_samples} whole samples: jittered sampling needs a delay within one period",
                parameter="modes",
                value=self.modes,
            )
        total = math.fsum(mode.probability for mode in modes)
        if abs(total - 1.0) > 1e-9:
            raise ConfigError(
                f"probabilities sum to {total!r}: they must sum to 1", parameter="modes", value=self.modes
            )
        clipped = tuple(TimingMode(p / total, min(max(s, 0.0), h), min(max(a, 0.0), h)) for p, s, a in modes)
        object.__setattr__(self, "h", h)
        object.__setattr__(self, "modes", clipped)

    @classmethod
    def delay(cls, h: float, tau: float = 0.0) -> Timing:
        """Periodic sampling at ``kh`` and a constant delay ``tau >= 0`` [s] (longer than ``h``: whole samples)."""
        return cls.delays(h, [tau], [1.0])

    @classmethod
    def delays(cls, h: float, taus: Sequence[float], probabilities: Sequence[float]) -> Timing:
        """Sampling at ``kh``; the delay ``taus[i]`` [s] with probability ``probabilities[i]``, i.i.d. per period.

        The delays must lie within one sample, ``[d h, (d + 1) h]`` for one integer ``d >= 0``
        (the input register has a fixed length); jitter across a whole sample is rejected.
        """
        h = _number("h", h)
        if not (math.isfinite(h) and h > 0.0):
            raise ConfigError(f"h = {h!r}: it must be a finite number > 0 [s]", parameter="h", value=h)
        taus = [_number("delay", t) for t in taus]
        if len(taus) != len(probabilities) or not taus:
            raise ConfigError(
                f"{len(taus)} delays and {len(probabilities)} probabilities: one probability per delay",
                parameter="probabilities",
                value=probabilities,
            )
        for tau in taus:
            if not (math.isfinite(tau) and tau >= 0.0):
                raise ConfigError(f"delay {tau!r} s: it must be a finite number >= 0", parameter="taus", value=taus)
        d = math.floor(min(taus) / h * (1 + _TIME_TOL))
        if max(taus) > (d + 1) * h * (1 + _TIME_TOL):
            raise ConfigError(
                f"delays {min(taus)!r} … {max(taus)!r} s span more than one period h = {h!r} s: "
                "jittered delays must lie within [d h, (d + 1) h] for one whole d",
                parameter="taus",
                value=taus,
            )
        modes = tuple(TimingMode(float(p), 0.0, tau - d * h) for p, tau in zip(probabilities, taus, strict=True))
        return cls(h, modes, d)

    @classmethod
    def sampling_jitter(
        cls, h: float, jitter: float, tau: float = 0.0, distribution: str = "uniform", points: int = 16
    ) -> Timing:
        """The controller FMU's clock: samples at ``kh + j_k``, its torque acting from ``kh + j_k + tau``.

        ``j_k`` in ``[0, J)`` is i.i.d., as the controller's ``jitter`` and ``jitter_distribution``
        draw it (``fmu_src/mk_onboard.py``): ``uniform``, or ``normal``, ``|N(0, J/3)|`` with the
        part beyond ``J`` clipped to just below ``J``.  It is discretised into ``points`` equal
        bins of ``[0, J)``, each at its midpoint with its probability (the clipped tail joins the
        last bin): a midpoint rule, its error in the statistics of second order in ``J/points``.

        Parameters
        ----------
        h : float
            The period Ts [s].
        jitter : float
            The bound J [s], ``0 <= J < h``.
        tau : float, optional
            The computation delay [s]; ``J + tau <= h`` (the torque acts within its period).
        distribution : {"uniform", "normal"}, optional
            The jitter's distribution.
        points : int, optional
            Number of bins, >= 1.
        """
        h, jitter, tau = _number("h", h), _number("jitter", jitter), _number("tau", tau)
        if not (math.isfinite(h) and h > 0.0):
            raise ConfigError(f"h = {h!r}: it must be a finite number > 0 [s]", parameter="h", value=h)
        if not (math.isfinite(jitter) and 0.0 <= jitter < h):
            raise ConfigError(
                f"jitter = {jitter!r} s: it must be in [0, h) = [0, {h!r})", parameter="jitter", value=jitter
            )
        if not (math.isfinite(tau) and tau >= 0.0 and jitter + tau <= h * (1 + _TIME_TOL)):
            raise ConfigError(
                f"delay {tau!r} s with a jitter of {jitter!r} s: jitter + delay must be in [0, h] = [0, {h!r}] "
                "(a torque acting after the next period's start is not modelled with jitter)",
                parameter="tau",
                value=tau,
            )
        if distribution not in ("uniform", "normal"):
            raise ConfigError(
                f"distribution = {distribution!r}: it must be 'uniform' or 'normal'",
                parameter="distribution",
                value=distribution,
            )
        if isinstance(points, bool) or not isinstance(points, int) or points < 1:
            raise ConfigError(f"points = {points!r}: it must be an integer >= 1", parameter="points", value=points)
        if jitter == 0.0:
            return cls(h, (TimingMode(1.0, 0.0, min(tau, h)),))
        edges = [jitter * i / points for i in range(points + 1)]
        if distribution == "uniform":
            probabilities = [1.0 / points] * points
        else:  # the half-normal CDF erf(x / (σ √2)), σ = J/3; the tail beyond J clipped into the last bin
            cdf = [math.erf(x / (jitter / 3.0 * math.sqrt(2.0))) for x in edges]
            probabilities = [cdf[i + 1] - cdf[i] for i in range(points)]
            probabilities[-1] += 1.0 - cdf[-1]
        modes = []
        for i, p in enumerate(probabilities):
            s = (edges[i] + edges[i + 1]) / 2.0
            modes.append(TimingMode(p, s, min(s + tau, h)))
        return cls(h, tuple(modes))


@dataclass(frozen=True, eq=False)  # arrays: compared by identity
class Forcing:
    """A deterministic forcing, periodic in samples: ``r(kh) = values[k mod N]``, then ``dr = S_r r dt``.

    Parameters
    ----------
    values : array_like, (N, p)
        The forcing's state at the start of each of the ``N`` periods of its cycle
        (one row: constant from period to period).
    """

    values: ArrayLike

    def __post_init__(self) -> None:
        v = _array("values", self.values)
        if v.ndim == 1:
            v = v.reshape(-1, 1) if v.size != 0 else v.reshape(0, 0)
        if v.ndim != 2 or v.shape[0] < 1 or not np.all(np.isfinite(v)):
            raise ConfigError("values: a finite (N, p) array with N >= 1", parameter="values", value=self.values)
        v.setflags(write=False)
        object.__setattr__(self, "values", v)


def _van_loan_many(F: Array, R: Array, Ts: Sequence[float]) -> list[tuple[Array, Array, Array]]:
    """:func:`van_loan` for several interval lengths, in one (batched) matrix exponential."""
    k = F.shape[0]
    C = np.zeros((3 * k, 3 * k))
    C[:k, :k] = -F
    C[:k, k : 2 * k] = np.eye(k)
    C[k : 2 * k, k : 2 * k] = -F
    C[k : 2 * k, 2 * k :] = R
    C[2 * k :, 2 * k :] = F.T
    X = scipy.linalg.expm(np.asarray(Ts, dtype=float)[:, None, None] * C)
    out = []
    for x in X:
        Phi = x[2 * k :, 2 * k :].T
        W = Phi @ x[k : 2 * k, 2 * k :]
        WW = Phi @ x[:k, 2 * k :]
        out.append((Phi, (W + W.T) / 2.0, (WW + WW.T) / 2.0))
    return out


def van_loan(F: Array, R: Array, T: float) -> tuple[Array, Array, Array]:
    """``e^{FT}``, ``∫_0^T e^{Fs} R e^{F's} ds`` and ``∫_0^T ∫_0^t e^{Fs} R e^{F's} ds dt``.

    Van Loan (1978), Theorem 1, with his ``A = F'``, ``Q = R``: the exponential of
    ``C = [[-F, I, 0], [0, -F, R], [0, 0, F']] T`` is ``[[·, ·, H1], [0, ·, G2], [0, 0, e^{F'T}]]``
    and the integrals are ``e^{FT} G2`` and ``e^{FT} H1``.

    Parameters
    ----------
    F : ndarray, (k, k)
        The system matrix [1/s].
    R : ndarray, (k, k)
        The incremental noise covariance [unit²/s].
    T : float
        The length of the interval [s], >= 0.

    Returns
    -------
    Phi : ndarray, (k, k)
        The transition matrix.
    W : ndarray, (k, k)
        The covariance the noise adds over ``[0, T]`` [unit²].
    WW : ndarray, (k, k)
        Its integral over the interval, ``∫_0^T W(t) dt`` [unit² s].
    """
    return _van_loan_many(np.asarray(F, dtype=float), np.asarray(R, dtype=float), [T])[0]


def _moment_integrals(items: Sequence[tuple[Array, Array, float]]) -> list[Array]:
    """``∫_0^T e^{Ft} M e^{F't} dt`` for each ``(F, M, T)``, all of one size, in one batched exponential.

    Van Loan: ``e^{FT}`` times the upper right block of ``expm([[-F, M], [0, F']] T)``.
    """
    if not items:
        return []
    k = items[0][0].shape[0]
    C = np.zeros((len(items), 2 * k, 2 * k))
    for C_i, (F, M, T) in zip(C, items, strict=True):
        C_i[:k, :k] = -F * T
        C_i[:k, k:] = M * T
        C_i[k:, k:] = F.T * T
    X = scipy.linalg.expm(C)
    out = np.swapaxes(X[:, k:, k:], 1, 2) @ X[:, :k, k:]
    return list((out + np.swapaxes(out, 1, 2)) / 2.0)


def _moment_integral(F: Array, M: Array, T: float) -> Array:
    """``∫_0^T e^{Ft} M e^{F't} dt`` (see :func:`_moment_integrals`)."""
    return _moment_integrals([(F, M, T)])[0]


class SampledPiece(NamedTuple):
    """The held system sampled over one piece of a period: see :func:`sample_piece`."""

    T: float
    Phi: Array
    W: Array
    WW: Array


def sample_piece(plant: Plant, T: float) -> SampledPiece:
    """The held system ``ξ = [x; u; r]`` of ``plant`` sampled exactly over ``T`` [s] (see :func:`van_loan`)."""
    F, R = plant.held()
    return SampledPiece(T, *van_loan(F, R, T))


class _ModeMap(NamedTuple):
    """One mode's period map and what the time average needs: see :func:`_compose`."""

    probability: float
    Phi: Array  # z_{k+1} from z_k
    Gam: Array  # z_{k+1} from r_k
    H: Array  # z_{k+1} from e_k = [v_k; d_k]
    W: Array  # covariance of the continuous noise's contribution to z_{k+1}
    pieces: tuple[tuple[SampledPiece, Array, Array], ...]  # (piece, T_ξ at its start, noise cov of ξ at its start)


class _Events(NamedTuple):
    """The working vector ``ω = [x; u acting; r; pending inputs (d + 1 slots); xc]`` and its event maps."""

    k: int  # size of ξ = [x; u; r]
    nz: int  # size of the period state z = [x; u; pending d slots; xc]
    p: int
    z_rows: Array  # indices of z in ω
    start: Array  # ω from [z; r; e] at the period's start
    sample: Array  # ω after the sampling instant, from ω before
    sample_noise: Array  # and from e = [v; d]
    release: Array  # ω after the actuation (u ← the oldest pending input, slot d), from ω before
    release_early: Array  # the same before this period's sample (the oldest in slot d - 1; d >= 1)


def _events(plant: Plant, controller: Controller, d: int) -> _Events:
    """The event maps of ``controller`` on ``plant`` with ``d`` whole samples of delay."""
    n, m, p, nc = plant.n, plant.m, plant.p, controller.nc
    ny = controller.Cy.shape[0]
    k = n + m + p
    size = k + m * (d + 1) + nc
    nz = n + m + m * d + nc
    xc = slice(size - nc, size)

    def pending(j: int) -> slice:
        return slice(k + m * j, k + m * (j + 1))

    z_rows = np.concatenate([np.arange(n + m), np.arange(k, k + m * d), np.arange(size - nc, size)])
    start = np.zeros((size, nz + p + ny + m))
    start[z_rows, np.arange(nz)] = 1.0
    start[n + m : k, nz : nz + p] = np.eye(p)
    # sample: y = Cy x + v; u = Cc xc + Dc y + d; xc ← Ac xc + Bc y; the pending inputs shift by one
    G = np.eye(size)
    E = np.zeros((size, ny + m))
    G[k : k + m * (d + 1)] = 0.0
    G[pending(0), :n] = controller.Dc @ controller.Cy
    G[pending(0), xc] = controller.Cc
    if controller.Dr.shape[1]:
        G[pending(0), n + m : k] = controller.Dr
    for j in range(d):
        G[pending(j + 1), pending(j)] = np.eye(m)
    E[pending(0), :ny] = controller.Dc
    E[pending(0), ny:] = np.eye(m)
    if nc:
        G[xc] = 0.0
        G[xc, xc] = controller.Ac
        G[xc, :n] = controller.Bc @ controller.Cy
        E[xc, :ny] = controller.Bc
    # release: u ← the oldest pending input, that slot cleared: slot d after this period's sample has
    # shifted the inputs by one, slot d - 1 before it (only with d >= 1: else the sample comes first)
    releases = []
    for oldest in (d, max(d - 1, 0)):
        Rl = np.eye(size)
        Rl[n : n + m] = 0.0
        Rl[n : n + m, pending(oldest)] = np.eye(m)
        Rl[pending(oldest)] = 0.0
        releases.append(Rl)
    return _Events(k, nz, p, z_rows, start, G, E, releases[0], releases[1])


def _segments(mode: TimingMode, h: float) -> list[tuple[float, int]]:
    """The period as ``(length of the flow before, event)``: 0 sample, 1 release, 2 the period's end."""
    (t1, e1), (t2, e2) = sorted([(mode.sample, 0), (mode.actuation, 1)])  # at one instant: sample first
    return [(t1, e1), (t2 - t1, e2), (h - t2, 2)]


def _piece_key(T: float, h: float) -> float:
    return round(T / h, 12)


def _pieces(plant: Plant, timing: Timing) -> dict[float, SampledPiece]:
    """The plant sampled over every flow length the timing's modes need, in one batched exponential."""
    lengths = sorted({T for mode in timing.modes for T, _ in _segments(mode, timing.h) if T > _TIME_TOL * timing.h})
    F, R = plant.held()
    return {
        _piece_key(T, timing.h): SampledPiece(T, *out)
        for T, out in zip(lengths, _van_loan_many(F, R, lengths), strict=True)
    }


def _compose(ev: _Events, pieces: dict[float, SampledPiece], mode: TimingMode, h: float) -> _ModeMap:
    """One period of one timing mode as a linear map on ``[z_k; r_k; e_k]``, composed event by event.

    ``ω = Tm [z; r; e] + w``, ``w`` the continuous noise so far, of covariance ``Nw``.
    """
    k, nz, p = ev.k, ev.nz, ev.p
    Tm = ev.start
    Nw = np.zeros((Tm.shape[0], Tm.shape[0]))
    found = []
    sampled = False
    for T, event in _segments(mode, h):
        if T > _TIME_TOL * h:
            piece = pieces[_piece_key(T, h)]
            found.append((piece, Tm[:k], Nw[:k, :k]))
            Tm = np.concatenate([piece.Phi @ Tm[:k], Tm[k:]])
            Nw = Nw.copy()
            Nw[:k] = piece.Phi @ Nw[:k]
            Nw[:, :k] = Nw[:, :k] @ piece.Phi.T
            Nw[:k, :k] += piece.W
        if event == 0:
            Tm = ev.sample @ Tm
            Tm[:, nz + p :] += ev.sample_noise
            Nw = ev.sample @ Nw @ ev.sample.T
            sampled = True
        elif event == 1:
            release = ev.release if sampled else ev.release_early
            Tm = release @ Tm
            Nw = release @ Nw @ release.T
    Tz = Tm[ev.z_rows]
    return _ModeMap(
        mode.probability,
        Tz[:, :nz],
        Tz[:, nz : nz + p],
        Tz[:, nz + p :],
        Nw[np.ix_(ev.z_rows, ev.z_rows)],
        tuple(found),
    )


class RmsParts(NamedTuple):
    """An RMS and its parts: ``total² = deterministic² + stochastic²`` [output unit]."""

    total: float
    deterministic: float
    stochastic: float


@dataclass(frozen=True, eq=False)  # arrays: compared by identity
class Prediction:
    """The stationary statistics of a sampled loop (see :func:`predict`).

    Attributes
    ----------
    stable : bool
        Mean-square stable (the cycle's second-moment operator's spectral radius below 1).
        If not, the moments are NaN.
    spectral_radius : float
        Of the second-moment operator ``Σ ↦ Σ_i p_i Φ_i Σ Φ_i'`` of one period (one mode:
        ``ρ(Φ)²``); for a cycle of ``N`` periods, that of the cycle to the power ``1/N``.
    covariances : ndarray, (N_loop, nz, nz)
        Stationary second moment of the noise-driven part of ``z`` at the start of each period
        of the loop's cycle (the plants' and controllers': 1 for a time-invariant loop).
    moment_stochastic, moment_deterministic : ndarray, (n + m, n + m)
        Time average over the cycle of ``E[ξ ξ']``, ``ξ = [x; u]``, of the noise-driven and of
        the forcing-driven part (intersample included).
    means : ndarray, (N, nz)
        The forcing-driven mean of ``z`` at the start of each period of the cycle (the forcing's
        and the loop's).
    seconds : ndarray, (N, nz, nz)
        The forcing-driven second moment of ``z`` there (one mode: ``m m'``; with jitter, larger).
    cost_weight : ndarray, (n + m, n + m)
        The cost weight on ``[x; u]`` (the cycle's average, for a time-varying plant).
    h : float
        The period [s].
    n : int
        The number of the plant's states.
    """

    stable: bool
    spectral_radius: float
    covariances: Array
    moment_stochastic: Array
    moment_deterministic: Array
    means: Array
    seconds: Array
    cost_weight: Array
    h: float
    n: int

    @property
    def covariance(self) -> Array:
        """The noise-driven second moment of ``z`` at the start of the cycle's first period."""
        return self.covariances[0]

    def mean_square(self, W: Array) -> RmsParts:
        """Time-averaged ``E[ξ' W ξ]`` for a weight ``W`` on ``[x; u]`` (or on ``x`` alone), in parts."""
        W = np.array(W, dtype=float)
        k = self.moment_stochastic.shape[0]
        if W.shape == (self.n, self.n):
            W = np.pad(W, ((0, k - self.n), (0, k - self.n)))
        if W.shape != (k, k):
            raise ConfigError(f"W: shape {W.shape}, it must be ({self.n}, {self.n}) or ({k}, {k})", parameter="W")
        det = float(np.sum(W * self.moment_deterministic))
        sto = float(np.sum(W * self.moment_stochastic))
        return RmsParts(det + sto, det, sto)

    def rms(self, C: Array) -> RmsParts:
        """The RMS over time of ``y = C ξ`` (``C`` on ``x`` or on ``[x; u]``; a vector output: of ``|y|``)."""
        C = np.atleast_2d(_array("C", C))
        total, det, sto = self.mean_square(C.T @ C)
        return RmsParts(*(math.sqrt(max(v, 0.0)) if math.isfinite(v) else math.nan for v in (total, det, sto)))

    def mean_square_at_starts(self, W: Array) -> RmsParts:
        """``E[z' W z]`` at the periods' starts, averaged over the cycle, in parts.

        ``z = [x; u acting; inputs computed, not yet acting; xc]`` (the controller's own states
        last): what is held between samples, as a wheel-rate estimate, is read here.
        """
        W = np.array(W, dtype=float)
        nz = self.covariances.shape[1]
        if W.shape != (nz, nz):
            raise ConfigError(f"W: shape {W.shape}, it must be ({nz}, {nz})", parameter="W")
        det = float(np.mean(np.sum(W * self.seconds, axis=(1, 2))))
        sto = float(np.mean(np.sum(W * self.covariances, axis=(1, 2))))
        return RmsParts(det + sto, det, sto)

    @property
    def cost(self) -> RmsParts:
        """The time-averaged cost ``J = E[x'Q1x + 2x'Q12u + u'Q2u]``, in parts."""
        return self.mean_square(self.cost_weight)


def _block_diag(a: Array, b: Array) -> Array:
    """``[[a, 0], [0, b]]``."""
    out = np.zeros((a.shape[0] + b.shape[0], a.shape[1] + b.shape[1]))
    out[: a.shape[0], : a.shape[1]] = a
    out[a.shape[0] :, a.shape[1] :] = b
    return out


def _average_items(
    plant: Plant, maps: Sequence[_ModeMap], joint: Array, Re: Array, noise: bool
) -> tuple[list[tuple[Array, Array, float]], list[float], Array]:
    """What ``∫ E[ξ ξ'] dt`` over one period of ``ξ = [x; u; r]`` needs, given the joint moment of
    ``[z; r]`` at its start: the moment integrals (``F``, start moment, length), their weights (the
    modes' probabilities) and the noise's own part (``Σ_i p_i Σ_pieces WW``)."""
    F, _ = plant.held()
    k = F.shape[0]
    M = _block_diag(joint, Re if noise else np.zeros_like(Re))
    items, weights, own = [], [], np.zeros((k, k))
    for mm in maps:
        for piece, T, N in mm.pieces:
            items.append((F, T @ M @ T.T + (N if noise else 0.0), piece.T))
            weights.append(mm.probability)
            if noise:
                own += mm.probability * piece.WW
    return items, weights, own


def _weighted(terms: Sequence[tuple[float, Array]]) -> Array:
    """``Σ w_i a_i`` of arrays of one shape."""
    out = np.zeros_like(terms[0][1], dtype=float)
    for w, a in terms:
        out += w * a
    return out


def _kron(a: Array) -> Array:
    """``a ⊗ a`` (numpy's kron, without its generality)."""
    n = a.shape[0]
    return (a[:, None, :, None] * a[None, :, None, :]).reshape(n * n, n * n)


def _lyapunov(Phi: Array, Q: Array) -> Array:
    """``X = Φ X Φ' + Q`` (small: the stacked linear system; larger: scipy's bilinear transformation)."""
    nz = Phi.shape[0]
    if nz <= 12:
        X = np.linalg.solve(np.eye(nz * nz) - _kron(Phi), Q.ravel()).reshape(nz, nz)
    else:
        X = scipy.linalg.solve_discrete_lyapunov(Phi, Q)
    return (X + X.T) / 2.0


def _cycle(seq: Sequence[Sequence[_ModeMap]]) -> tuple[float, Array | None, list[Array] | None]:
    """The per-period spectral radius of the cycle's second-moment operator; its matrix (the product over
    the cycle) and each period's ``Σ p_i Φ_i ⊗ Φ_i`` if any period has more than one mode, else None."""
    N = len(seq)
    if all(len(maps) == 1 for maps in seq):
        Psi = np.eye(seq[0][0].Phi.shape[0])
        for maps in seq:
            Psi = maps[0].Phi @ Psi
        rho = float(np.max(np.abs(np.linalg.eigvals(Psi)))) if Psi.size else 0.0
        return rho ** (2.0 / N), None, None
    Ls = [_weighted([(mm.probability, _kron(mm.Phi)) for mm in maps]) for maps in seq]
    Lc = np.eye(Ls[0].shape[0])
    for Lk in Ls:
        Lc = Lk @ Lc  # type: ignore[assignment]
    rho = float(np.max(np.abs(np.linalg.eigvals(Lc)))) if Lc.size else 0.0
    return rho ** (1.0 / N), Lc, Ls  # type: ignore[return-value]


def _power_cycle(Ls: Sequence[Array]) -> Array:
    """``L_{N-1} ⋯ L_0``."""
    out = np.eye(Ls[0].shape[0])
    for Lk in Ls:
        out = Lk @ out
    return out


def _periodic_moments(
    seq: Sequence[Sequence[_ModeMap]], cs: Sequence[Array], Lc: Array | None, Ls: Sequence[Array] | None
) -> list[Array]:
    """The periodic solution of ``Σ_{k+1} = Σ_i p_i Φ_{k,i} Σ_k Φ_{k,i}' + C_k`` over the cycle.

    One mode per period: the cycle's monodromy ``Ψ`` and one Lyapunov equation; else the stacked
    second moments, ``(I - L_cycle) vec Σ_0 = Σ_k L_{N-1} ⋯ L_{k+1} vec C_k``.
    """
    nz = cs[0].shape[0]
    if Ls is None:
        Psi, acc = np.eye(nz), np.zeros((nz, nz))
        for maps, c in zip(seq, cs, strict=True):
            Phi = maps[0].Phi
            Psi, acc = Phi @ Psi, Phi @ acc @ Phi.T + c
        out = [_lyapunov(Psi, acc)]
        for maps, c in zip(seq[:-1], cs[:-1], strict=True):
            Phi = maps[0].Phi
            out.append(Phi @ out[-1] @ Phi.T + c)
    else:
        assert Lc is not None
        b = np.zeros(nz * nz)
        for Lk, c in zip(Ls, cs, strict=True):
            b = Lk @ b + c.ravel()
        s = np.linalg.solve(np.eye(nz * nz) - Lc, b)
        out = [s.reshape(nz, nz)]
        for Lk, c in zip(Ls[:-1], cs[:-1], strict=True):
            out.append((Lk @ out[-1].ravel() + c.ravel()).reshape(nz, nz))
    return [(x + x.T) / 2.0 for x in out]


def _periodic_means(seq: Sequence[Sequence[_ModeMap]], values: Array) -> Array:
    """The periodic mean ``m_{k+1} = Φ̄_k m_k + Γ̄_k r_k`` (``Φ̄ = Σ p_i Φ_i``) of the forcing-driven part of ``z``."""
    N, nz = len(seq), seq[0][0].Phi.shape[0]
    bars = [
        (_weighted([(mm.probability, mm.Phi) for mm in maps]), _weighted([(mm.probability, mm.Gam) for mm in maps]))
        for maps in seq
    ]
    P, b = np.eye(nz), np.zeros(nz)
    for (Phib, Gamb), rk in zip(bars, values, strict=True):
        P, b = Phib @ P, Phib @ b + Gamb @ rk
    means = np.zeros((N, nz))
    means[0] = np.linalg.solve(np.eye(nz) - P, b)
    for j in range(1, N):
        Phib, Gamb = bars[j - 1]
        means[j] = Phib @ means[j - 1] + Gamb @ values[j - 1]
    return means


def _cycle_of(name: str, value: object, kind: type) -> list:  # type: ignore[type-arg]
    """``value`` as a list of ``kind`` (one, or a cycle), or a ConfigError."""
    items = [value] if isinstance(value, kind) else list(value)  # type: ignore[call-overload]
    if not items or not all(isinstance(item, kind) for item in items):
        raise ConfigError(f"{name}: a {kind.__name__} or a non-empty sequence of them", parameter=name)
    return items


def predict(
    plant: Plant | Sequence[Plant],
    controller: Controller | Sequence[Controller],
    timing: Timing,
    forcing: Forcing | None = None,
) -> Prediction:
    """Stationary statistics of the sampled loop ``plant`` – ``controller`` with ``timing``.

    Parameters
    ----------
    plant : Plant or sequence of Plant
        The continuous plant, its noise and cost; a sequence: a plant for each period of a cycle
        of ``N`` periods (a linear time-varying loop, periodic in samples), all of one shape.
    controller : Controller or sequence of Controller
        The discrete controller and its noises; a sequence: one for each period of the cycle.
    timing : Timing
        The period, the sampling and actuation offsets (their distribution) and whole-sample delay.
    forcing : Forcing, optional
        The deterministic forcing's values at the periods' starts (``p`` columns, as ``plant.E``).
        The plants, the controllers and the forcing's rows are each 1 or the cycle's ``N``.

    Returns
    -------
    Prediction
        Stability, spectral radius, the stationary moments and from them the cost and any RMS.
    """
    plants: list[Plant] = _cycle_of("plant", plant, Plant)
    controllers: list[Controller] = _cycle_of("controller", controller, Controller)
    first, ctrl = plants[0], controllers[0]
    p = first.p
    values = forcing.values if forcing is not None else np.zeros((1, p))
    N = max(len(plants), len(controllers), len(values))
    for name, count in (("plants", len(plants)), ("controllers", len(controllers)), ("forcing values", len(values))):
        if count not in (1, N):
            raise ConfigError(f"{count} {name} in a cycle of {N} periods: 1 or {N}", parameter=name)
    for pl in plants:
        if (pl.n, pl.m, pl.p) != (first.n, first.m, p):
            raise ConfigError("plant: the cycle's plants differ in shape", parameter="plant")
    for other in controllers:
        if other.Cy.shape != ctrl.Cy.shape or other.Dc.shape != ctrl.Dc.shape or other.nc != ctrl.nc:
            raise ConfigError("controller: the cycle's controllers differ in shape", parameter="controller")
    for other in controllers:
        if other.Dr.shape[1] not in (0, p):
            raise ConfigError(
                f"controller: Dr has {other.Dr.shape[1]} columns for a plant with E of {p}", parameter="Dr"
            )
    if ctrl.Cy.shape[1] != first.n or ctrl.Dc.shape[0] != first.m:
        raise ConfigError(
            f"controller: Cy is {ctrl.Cy.shape} and Dc {ctrl.Dc.shape} for a plant of "
            f"{first.n} states and {first.m} inputs",
            parameter="controller",
        )
    if values.shape[1] != p:
        raise ConfigError(f"forcing: {values.shape[1]} columns for a plant with E of {p}", parameter="forcing")
    pieces = [_pieces(pl, timing) for pl in plants]
    events = [_events(first, other, timing.whole_samples) for other in controllers]
    # the loop's own cycle (the plants and controllers: 1 or N periods); the forcing's may be longer
    n_loop = max(len(plants), len(controllers))
    loops = [
        [_compose(events[j % len(controllers)], pieces[j % len(plants)], mode, timing.h) for mode in timing.modes]
        for j in range(n_loop)
    ]
    nz = loops[0][0].Phi.shape[0]
    k = first.n + first.m
    weight = _weighted([(1.0 / n_loop, plants[j % len(plants)].cost_weight()) for j in range(n_loop)])
    rho, Lc, Ls = _cycle(loops)
    if not rho < 1.0:
        nan_k = np.full((k, k), math.nan)
        nans = np.full((n_loop, nz, nz), math.nan)
        means = np.full((N, nz), math.nan)
        seconds_nan = np.full((N, nz, nz), math.nan)
        return Prediction(False, rho, nans, nan_k, nan_k.copy(), means, seconds_nan, weight, timing.h, first.n)
    Res = [_block_diag(other.R2, other.Ru) for other in controllers]
    # the noise-driven part: Σ_{k+1} = Σ_i p_i (Φ_i Σ_k Φ_i' + H_i Re H_i' + W_i), periodic over the loop's cycle
    cs = [
        _weighted([(mm.probability, mm.H @ Res[j % len(Res)] @ mm.H.T + mm.W) for mm in maps])
        for j, maps in enumerate(loops)
    ]
    sigmas = _periodic_moments(loops, cs, Lc, Ls)
    # the time averages: the integrals are linear in the start moments, so all the periods of one loop
    # add their moments first; then all the moment integrals in one batched exponential
    items: list[tuple[Array, Array, float]] = []
    weights: list[float] = []
    parts: list[int] = []  # 0: noise-driven, 1: forcing-driven
    sto = np.zeros((k + p, k + p))
    for j, (maps, sig) in enumerate(zip(loops, sigmas, strict=True)):
        it, wt, own = _average_items(
            plants[j % len(plants)], maps, _block_diag(sig, np.zeros((p, p))), Res[j % len(Res)], True
        )
        items += it
        weights += wt
        parts += [0] * len(it)
        sto += own
    sto_scale = timing.h * n_loop
    # the forcing-driven part, random only through the timing, periodic over the whole cycle
    rows = np.array([values[j % len(values)] for j in range(N)])
    means = np.zeros((N, nz))
    seconds = np.zeros((N, nz, nz))
    if p and np.any(rows):
        seq = [loops[j % n_loop] for j in range(N)]
        means = _periodic_means(seq, rows)
        if Ls is None:  # one mode: deterministic, its second moment m m'
            seconds = means[:, :, None] * means[:, None, :]
        else:
            Ls_full = [Ls[j % n_loop] for j in range(N)]
            Lc_full = Lc if N == n_loop else _power_cycle(Ls_full)
            dcs = []
            for maps, m_k, r_k in zip(seq, means, rows, strict=True):
                c = np.zeros((nz, nz))
                for mm in maps:
                    g, f = mm.Gam @ r_k, mm.Phi @ m_k
                    c += mm.probability * (np.outer(f, g) + np.outer(g, f) + np.outer(g, g))
                dcs.append(c)
            seconds = np.array(_periodic_moments(seq, dcs, Lc_full, Ls_full))
        for j, maps in enumerate(loops):
            idx = np.arange(j, N, n_loop)
            m_j, r_j = means[idx], rows[idx]
            cross = m_j.T @ r_j
            joint = np.block([[seconds[idx].sum(axis=0), cross], [cross.T, r_j.T @ r_j]])
            it, wt, _ = _average_items(plants[j % len(plants)], maps, joint, Res[j % len(Res)], False)
            items += it
            weights += wt
            parts += [1] * len(it)
    det = np.zeros((k + p, k + p))
    for integral, w, part in zip(_moment_integrals(items), weights, parts, strict=True):
        if part:
            det += w * integral
        else:
            sto += w * integral
    sto = sto[:k, :k] / sto_scale
    det = det[:k, :k] / (timing.h * N)
    return Prediction(True, rho, np.array(sigmas), sto, det, means, seconds, weight, timing.h, first.n)


# --- the first model: a double integrator per axis under the sampled PD law -------------------------


def double_integrator(
    accel_noise: float = 0.0,
    weight_e: float = 1.0,
    weight_w: float = 0.0,
    forcing: Array | None = None,
    forcing_dynamics: Array | None = None,
) -> Plant:
    """One axis of the linearised loop: the tracking error ``e``, ``ë = w + E r``, ``w`` held (ZOH).

    State ``x = [e, ė]`` [m, m/s], input ``w`` [m/s²].

    Parameters
    ----------
    accel_noise : float, optional
        Two-sided spectral density of a white acceleration noise on ``ë`` [m²/s³]. Default 0.
    weight_e, weight_w : float, optional
        The cost ``J = E[weight_e e² + weight_w w²]``. Default ``E[e²]``.
    forcing : array_like, (p,), optional
        How the forcing's state enters ``ë`` (``E = [0; forcing]``), e.g. the reference's
        acceleration change inside a period.  Default: none.
    forcing_dynamics : array_like, (p, p), optional
        ``S_r``, the forcing's own dynamics inside a period [1/s].  Default 0 (held).
    """
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    B = np.array([[0.0], [1.0]])
    E = None
    if forcing is not None:
        f = np.atleast_1d(np.array(forcing, dtype=float))
        E = np.vstack([np.zeros_like(f), f])
    return Plant(
        A,
        B,
        R1c=np.diag([0.0, accel_noise]),
        Q1=np.diag([weight_e, 0.0]),
        Q2=np.array([[weight_w]]),
        E=E,
        S_r=forcing_dynamics,
    )


def pd_controller(
    K0: float, K1: float, position_noise: float = 0.0, rate_noise: float = 0.0, w_noise: float = 0.0
) -> Controller:
    """The sampled PD law of eq. (10) on one axis, ``w_k = -K1 ė_k - K0 e_k`` (``ζ̈_d`` cancels in ``ë``).

    Parameters
    ----------
    K0 : float
        Position gain [1/s²].
    K1 : float
        Velocity gain [1/s].
    position_noise, rate_noise : float, optional
        Variances of white noise on the sampled ``e`` [m²] and ``ė`` [m²/s²]. Default 0.
    w_noise : float, optional
        Variance of white noise added to each computed ``w`` [m²/s⁴]. Default 0.
    """
    for name, value in (("K0", K0), ("K1", K1)):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ConfigError(f"{name} = {value!r}: it must be a finite number", parameter=name, value=value)
    return Controller(
        Cy=np.eye(2),
        Dc=np.array([[-K0, -K1]]),
        R2=np.diag([position_noise, rate_noise]),
        Ru=np.array([[w_noise]]),
    )


def double_integrator_loop(
    K0: float,
    K1: float,
    Ts: float,
    tau: float | Sequence[float] = 0.0,
    probabilities: Sequence[float] | None = None,
    **noise: float,
) -> tuple[Plant, Controller, Timing]:
    """The double integrator, the PD law and the timing, ready for :func:`predict`.

    Parameters
    ----------
    K0, K1 : float
        The gains [1/s², 1/s].
    Ts : float
        The controller's period [s].
    tau : float or sequence of float, optional
        The computation delay [s] (``Ts``: one sample of delay); a sequence: the jittered
        delay's values, with ``probabilities``.  Default 0.
    probabilities : sequence of float, optional
        The probabilities of the delays in ``tau``.
    **noise : float
        ``accel_noise`` (for :func:`double_integrator`), ``position_noise``, ``rate_noise``,
        ``w_noise`` (for :func:`pd_controller`).
    """
    rest = dict(noise)
    plant = double_integrator(accel_noise=rest.pop("accel_noise", 0.0))
    controller = pd_controller(K0, K1, **rest)
    if isinstance(tau, (int, float)):
        timing = Timing.delay(Ts, float(tau))
    else:
        timing = Timing.delays(Ts, list(tau), list(probabilities) if probabilities is not None else [])
    return plant, controller, timing


def double_integrator_tracking(
    K0: float,
    K1: float,
    Ts: float,
    harmonics: Sequence[tuple[float, float, float]],
    cycle: int,
    tau: float | Sequence[float] = 0.0,
    probabilities: Sequence[float] | None = None,
    **noise: float,
) -> tuple[Plant, Controller, Timing, Forcing]:
    """One axis following ``ζ_d(t) = c + Σ_i A_i cos(ω_i t + φ_i)`` under the law (10), ready for :func:`predict`.

    The law feeds the reference's acceleration forward as sampled, ``w_k = ζ̈_d(t_k) - K1 ė_k - K0 e_k``,
    and holds it: the error obeys ``ë = w_k - ζ̈_d(t)`` between samples, driven by how much the
    reference's acceleration changes inside a period (the deterministic part of the prediction).  Each
    harmonic's acceleration is a forcing state ``[a_i, ȧ_i]`` with ``ä_i = -ω_i² a_i``.

    Parameters
    ----------
    K0, K1 : float
        The gains [1/s², 1/s].
    Ts : float
        The controller's period [s].
    harmonics : sequence of (float, float, float)
        ``(A_i [m], ω_i [rad/s], φ_i [rad])`` (the constant ``c`` does not enter).
    cycle : int
        The number of periods after which the reference repeats: every ``ω_i · cycle · Ts`` a whole
        multiple of 2π (to 1e-9 relative).
    tau, probabilities, **noise
        As for :func:`double_integrator_loop`.
    """
    if isinstance(cycle, bool) or not isinstance(cycle, int) or cycle < 1:
        raise ConfigError(f"cycle = {cycle!r}: it must be an integer >= 1", parameter="cycle", value=cycle)
    if not harmonics:
        raise ConfigError("harmonics: at least one (amplitude, omega, phase)", parameter="harmonics", value=harmonics)
    plant0, controller0, timing = double_integrator_loop(K0, K1, Ts, tau, probabilities, **noise)
    p = 2 * len(harmonics)
    S_r = np.zeros((p, p))
    values = np.zeros((cycle, p))
    t = np.arange(cycle) * timing.h
    for i, (A, omega, phase) in enumerate(harmonics):
        A, omega, phase = float(A), float(omega), float(phase)
        turns = omega * cycle * timing.h / (2 * math.pi)
        if not (math.isfinite(A) and math.isfinite(omega) and math.isfinite(phase)):
            raise ConfigError(f"harmonic {i}: {harmonics[i]!r}: it must be finite", parameter="harmonics")
        if abs(turns - round(turns)) > 1e-9 * max(1.0, abs(turns)):
            raise ConfigError(
                f"harmonic {i}: ω = {omega!r} rad/s does not repeat after {cycle} periods of {timing.h!r} s "
                f"({turns!r} turns)",
                parameter="cycle",
                value=cycle,
            )
        S_r[2 * i, 2 * i + 1], S_r[2 * i + 1, 2 * i] = 1.0, -(omega**2)
        values[:, 2 * i] = -A * omega**2 * np.cos(omega * t + phase)  # ζ̈_d,i
        values[:, 2 * i + 1] = A * omega**3 * np.sin(omega * t + phase)  # its derivative
    E = np.zeros((2, p))
    E[1, 0::2] = -1.0  # ë = w - Σ a_i
    plant = Plant(plant0.A, plant0.B, plant0.R1c, plant0.Q1, plant0.Q12, plant0.Q2, E, S_r)
    Dr = np.zeros((1, p))
    Dr[0, 0::2] = 1.0  # w_k += ζ̈_d(t_k)
    c0 = controller0
    controller = Controller(c0.Cy, c0.Dc, R2=c0.R2, Ru=c0.Ru, Dr=Dr)
    return plant, controller, timing, Forcing(values)
