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
        n = self.n
        out = np.empty((n + self.m, n + self.m))
        out[:n, :n], out[:n, n:], out[n:, :n], out[n:, n:] = self.Q1, self.Q12, self.Q12.T, self.Q2
        return out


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


class _ModeBatch(NamedTuple):
    """One timing mode's period map over the loop's cycle (leading axis: its ``L`` periods): see :func:`_compose`."""

    probability: float
    Phi: Array  # (L, nz, nz): z_{k+1} from z_k
    Gam: Array  # (L, nz, p): from r_k
    H: Array  # (L, nz, ne): from e_k = [v_k; d_k]
    W: Array  # (L, nz, nz): covariance of the continuous noise's contribution to z_{k+1}
    pieces: tuple[tuple[float, Array, Array, Array], ...]  # (length, WW, T_ξ, noise cov of ξ) at each flow's start


class _Events(NamedTuple):
    """The working vector ``ω = [x; u acting; r; pending inputs (d + 1 slots); xc]`` and its event maps."""

    k: int  # size of ξ = [x; u; r]
    nz: int  # size of the period state z = [x; u; pending d slots; xc]
    p: int
    z_rows: Array  # indices of z in ω
    start: Array  # (size, cols): ω from [z; r; e] at the period's start
    sample: Array  # (Lc, size, size): ω after the sampling instant, from ω before, per controller
    sample_noise: Array  # (Lc, size, ne): and from e = [v; d]
    release: Array  # (size, size): ω after the actuation (u ← the oldest pending input, slot d)
    release_early: Array  # the same before this period's sample (the oldest in slot d - 1; d >= 1)


def _events(plant: Plant, controllers: Sequence[Controller], d: int) -> _Events:
    """The event maps of each of ``controllers`` on ``plant``'s shape with ``d`` whole samples of delay."""
    ctrl = controllers[0]
    n, m, p, nc = plant.n, plant.m, plant.p, ctrl.nc
    ny = ctrl.Cy.shape[0]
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
    # sample: y = Cy x + v; u = Cc xc + Dc y + Dr r + d; xc ← Ac xc + Bc y; the pending inputs shift by one
    L = len(controllers)
    G = np.broadcast_to(np.eye(size), (L, size, size)).copy()
    E = np.zeros((L, size, ny + m))
    G[:, k : k + m * (d + 1)] = 0.0
    G[:, pending(0), :n] = np.array([c.Dc @ c.Cy for c in controllers])
    G[:, pending(0), xc] = np.array([c.Cc for c in controllers])
    if p and ctrl.Dr.shape[1]:
        G[:, pending(0), n + m : k] = np.array([c.Dr if c.Dr.shape[1] else np.zeros((m, p)) for c in controllers])
    for j in range(d):
        G[:, pending(j + 1), pending(j)] = np.eye(m)
    E[:, pending(0), :ny] = np.array([c.Dc for c in controllers])
    E[:, pending(0), ny:] = np.eye(m)
    if nc:
        G[:, xc] = 0.0
        G[:, xc, xc] = np.array([c.Ac for c in controllers])
        G[:, xc, :n] = np.array([c.Bc @ c.Cy for c in controllers])
        E[:, xc, :ny] = np.array([c.Bc for c in controllers])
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


def _held_all(plants: Sequence[Plant]) -> tuple[Array, Array]:
    """``F`` and ``R`` of each plant's held system, stacked: (Lp, k, k)."""
    held = [pl.held() for pl in plants]
    return np.array([F for F, _ in held]), np.array([R for _, R in held])


def _pieces(plants: Sequence[Plant], timing: Timing) -> dict[float, tuple[float, Array, Array, Array]]:
    """Each plant sampled over every flow length the modes need: ``(T, Φ, W, WW)``, each (Lp, k, k).

    All of Van Loan's exponentials (:func:`van_loan`) in one batched call.
    """
    h = timing.h
    lengths = sorted({T for mode in timing.modes for T, _ in _segments(mode, h) if T > _TIME_TOL * h})
    F, R = _held_all(plants)
    Lp, k = F.shape[0], F.shape[1]
    C = np.zeros((Lp, 3 * k, 3 * k))
    C[:, :k, :k] = -F
    C[:, :k, k : 2 * k] = np.eye(k)
    C[:, k : 2 * k, k : 2 * k] = -F
    C[:, k : 2 * k, 2 * k :] = R
    C[:, 2 * k :, 2 * k :] = np.swapaxes(F, 1, 2)
    if not lengths:
        return {}
    X = scipy.linalg.expm(np.concatenate([C * T for T in lengths])).reshape(len(lengths), Lp, 3 * k, 3 * k)
    out = {}
    for T, x in zip(lengths, X, strict=True):
        Phi = np.swapaxes(x[:, 2 * k :, 2 * k :], 1, 2)
        W = Phi @ x[:, k : 2 * k, 2 * k :]
        WW = Phi @ x[:, :k, 2 * k :]
        out[_piece_key(T, h)] = (T, Phi, (W + np.swapaxes(W, 1, 2)) / 2.0, (WW + np.swapaxes(WW, 1, 2)) / 2.0)
    return out


def _compose(
    ev: _Events, pieces: dict[float, tuple[float, Array, Array, Array]], mode: TimingMode, h: float, L: int
) -> _ModeBatch:
    """One period of one timing mode as a linear map on ``[z_k; r_k; e_k]``, composed event by event, for
    each of the ``L`` periods of the loop's cycle at once.

    ``ω = Tm [z; r; e] + w``, ``w`` the continuous noise so far, of covariance ``Nw``.
    """
    k, nz, p = ev.k, ev.nz, ev.p
    lp = next(iter(pieces.values()))[1].shape[0] if pieces else 1
    jp, jc = np.arange(L) % lp, np.arange(L) % ev.sample.shape[0]
    G, E = ev.sample[jc], ev.sample_noise[jc]
    size = ev.start.shape[0]
    Tm = np.broadcast_to(ev.start, (L, *ev.start.shape)).copy()
    Nw = np.zeros((L, size, size))
    found = []
    sampled = False
    for T, event in _segments(mode, h):
        if T > _TIME_TOL * h:
            _, Phi_all, W_all, WW_all = pieces[_piece_key(T, h)]
            Phi, W = Phi_all[jp], W_all[jp]
            found.append((T, WW_all[jp], Tm[:, :k].copy(), Nw[:, :k, :k].copy()))
            Tm[:, :k] = Phi @ Tm[:, :k]
            Nw[:, :k] = Phi @ Nw[:, :k]
            Nw[:, :, :k] = Nw[:, :, :k] @ np.swapaxes(Phi, 1, 2)
            Nw[:, :k, :k] += W
        if event == 0:
            Tm = G @ Tm
            Tm[:, :, nz + p :] += E
            Nw = G @ Nw @ np.swapaxes(G, 1, 2)
            sampled = True
        elif event == 1:
            release = ev.release if sampled else ev.release_early
            Tm = release @ Tm
            Nw = release @ Nw @ release.T
    Tz = Tm[:, ev.z_rows]
    return _ModeBatch(
        mode.probability,
        Tz[:, :, :nz],
        Tz[:, :, nz : nz + p],
        Tz[:, :, nz + p :],
        Nw[:, ev.z_rows][:, :, ev.z_rows],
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
    """``[[a, 0], [0, b]]``, batched over a leading axis if ``a`` has one (``b`` broadcast to it)."""
    if a.ndim == 2:
        out = np.zeros((a.shape[0] + b.shape[0], a.shape[1] + b.shape[1]))
        out[: a.shape[0], : a.shape[1]] = a
        out[a.shape[0] :, a.shape[1] :] = b
        return out
    out = np.zeros((a.shape[0], a.shape[1] + b.shape[-2], a.shape[2] + b.shape[-1]))
    out[:, : a.shape[1], : a.shape[2]] = a
    out[:, a.shape[1] :, a.shape[2] :] = b
    return out


def _moment_starts(mode: _ModeBatch, M: Array, noise: bool) -> list[tuple[float, Array]]:
    """Each flow's length and ``E[ξ ξ']`` at its start, (L, k, k), from the joint moment ``M`` (L, cols, cols)
    of ``[z; r; e]`` at the period's start (the noise's own part included if ``noise``)."""
    out = []
    for T, _, Txi, Nxi in mode.pieces:
        start = Txi @ M @ np.swapaxes(Txi, 1, 2)
        out.append((T, start + Nxi if noise else start))
    return out


def _integrals(F: Array, starts: Sequence[tuple[float, Array, float]]) -> Array:
    """``Σ w ∫_0^T e^{F_j t} M_j e^{F_j' t} dt`` summed over the periods ``j`` and over ``starts`` = ``(T, M, w)``.

    Van Loan: ``e^{FT}`` times the upper right block of ``expm([[-F, M], [0, F']] T)``, all in one batch.
    """
    L, k = F.shape[0], F.shape[1]
    if not starts:
        return np.zeros((k, k))
    C = np.zeros((len(starts), L, 2 * k, 2 * k))
    for C_i, (T, M, _) in zip(C, starts, strict=True):
        C_i[:, :k, :k] = -F * T
        C_i[:, :k, k:] = M * T
        C_i[:, k:, k:] = np.swapaxes(F, 1, 2) * T
    X = scipy.linalg.expm(C.reshape(-1, 2 * k, 2 * k)).reshape(len(starts), L, 2 * k, 2 * k)
    out = np.swapaxes(X[:, :, k:, k:], 2, 3) @ X[:, :, :k, k:]
    w = np.array([w for _, _, w in starts])
    total = np.einsum("s,sjab->ab", w, out)
    return (total + total.T) / 2.0


def _moment_integral(F: Array, M: Array, T: float) -> Array:
    """``∫_0^T e^{Ft} M e^{F't} dt`` (Van Loan, see :func:`_integrals`)."""
    return _integrals(np.asarray(F, dtype=float)[None], [(T, np.asarray(M, dtype=float)[None], 1.0)])


def _kron(a: Array) -> Array:
    """``a ⊗ a`` (numpy's kron, without its generality), batched over a leading axis if ``a`` has one."""
    n = a.shape[-1]
    if a.ndim == 2:
        return (a[:, None, :, None] * a[None, :, None, :]).reshape(n * n, n * n)
    return (a[:, :, None, :, None] * a[:, None, :, None, :]).reshape(a.shape[0], n * n, n * n)


def _lyapunov(Phi: Array, Q: Array) -> Array:
    """``X = Φ X Φ' + Q`` (small: the stacked linear system; larger: scipy's bilinear transformation)."""
    nz = Phi.shape[0]
    if nz <= 12:
        X = np.linalg.solve(np.eye(nz * nz) - _kron(Phi), Q.ravel()).reshape(nz, nz)
    else:
        X = scipy.linalg.solve_discrete_lyapunov(Phi, Q)
    return (X + X.T) / 2.0


def _cycle(modes: Sequence[_ModeBatch]) -> tuple[float, Array | None]:
    """The per-period spectral radius of the loop cycle's second-moment operator, and each period's
    ``Σ_i p_i Φ_i ⊗ Φ_i`` (L, nz², nz²) if there is more than one mode, else None."""
    L = modes[0].Phi.shape[0]
    if len(modes) == 1:
        Psi = _product(modes[0].Phi, L)
        rho = float(np.max(np.abs(np.linalg.eigvals(Psi)))) if Psi.size else 0.0
        return rho ** (2.0 / L), None
    Ls = sum(mm.probability * _kron(mm.Phi) for mm in modes)
    assert isinstance(Ls, np.ndarray)
    Lc = _product(Ls, L)
    rho = float(np.max(np.abs(np.linalg.eigvals(Lc)))) if Lc.size else 0.0
    return rho ** (1.0 / L), Ls


def _product(maps: Array, N: int) -> Array:
    """``maps[(N-1) % L] ⋯ maps[1] maps[0]`` over ``N`` periods of a cycle of ``L = len(maps)`` maps."""
    out = np.eye(maps.shape[1])
    for j in range(N):
        out = maps[j % len(maps)] @ out
    return out


def _periodic_moments(Phi: Array | None, Ls: Array | None, cs: Array) -> Array:
    """The periodic solution of ``Σ_{j+1} = Σ_i p_i Φ_{j,i} Σ_j Φ_{j,i}' + C_j`` over ``N = len(cs)``
    periods (the maps' index ``j`` modulo their own cycle).

    One mode: ``Φ`` (L, nz, nz), the cycle's monodromy and one Lyapunov equation; else ``Ls``
    (L, nz², nz²), the stacked second moments, ``(I - L_cycle) vec Σ_0 = Σ_j L_{N-1} ⋯ L_{j+1} vec C_j``.
    """
    N, nz = cs.shape[0], cs.shape[1]
    out = np.zeros_like(cs)
    if Ls is None:
        assert Phi is not None
        L = Phi.shape[0]
        Psi, acc = np.eye(nz), np.zeros((nz, nz))
        for j in range(N):
            P = Phi[j % L]
            Psi, acc = P @ Psi, P @ acc @ P.T + cs[j]
        out[0] = _lyapunov(Psi, acc)
        for j in range(1, N):
            P = Phi[(j - 1) % L]
            out[j] = P @ out[j - 1] @ P.T + cs[j - 1]
    else:
        L = Ls.shape[0]
        b = np.zeros(nz * nz)
        for j in range(N):
            b = Ls[j % L] @ b + cs[j].ravel()
        out[0] = np.linalg.solve(np.eye(nz * nz) - _product(Ls, N), b).reshape(nz, nz)
        for j in range(1, N):
            out[j] = (Ls[(j - 1) % L] @ out[j - 1].ravel() + cs[j - 1].ravel()).reshape(nz, nz)
    return (out + np.swapaxes(out, 1, 2)) / 2.0


def _periodic_means(modes: Sequence[_ModeBatch], rows: Array) -> Array:
    """The periodic mean ``m_{j+1} = Φ̄_j m_j + Γ̄_j r_j`` (``Φ̄ = Σ p_i Φ_i``) of the forcing-driven part of ``z``."""
    N = rows.shape[0]
    Phib = sum(mm.probability * mm.Phi for mm in modes)
    Gamb = sum(mm.probability * mm.Gam for mm in modes)
    assert isinstance(Phib, np.ndarray)
    assert isinstance(Gamb, np.ndarray)
    L, nz = Phib.shape[0], Phib.shape[1]
    P, b = np.eye(nz), np.zeros(nz)
    for j in range(N):
        P, b = Phib[j % L] @ P, Phib[j % L] @ b + Gamb[j % L] @ rows[j]
    means = np.zeros((N, nz))
    means[0] = np.linalg.solve(np.eye(nz) - P, b)
    for j in range(1, N):
        means[j] = Phib[(j - 1) % L] @ means[j - 1] + Gamb[(j - 1) % L] @ rows[j - 1]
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
    # the loop's own cycle (the plants and controllers: 1 or N periods); the forcing's may be longer
    L = max(len(plants), len(controllers))
    jp, jc = np.arange(L) % len(plants), np.arange(L) % len(controllers)
    pieces = _pieces(plants, timing)
    events = _events(first, controllers, timing.whole_samples)
    modes = [_compose(events, pieces, mode, timing.h, L) for mode in timing.modes]
    nz = modes[0].Phi.shape[1]
    k = first.n + first.m
    weight = np.mean([pl.cost_weight() for pl in plants], axis=0)  # L is a multiple of len(plants)
    rho, Ls = _cycle(modes)
    if not rho < 1.0:
        nan_k = np.full((k, k), math.nan)
        nans = np.full((L, nz, nz), math.nan)
        means = np.full((N, nz), math.nan)
        seconds_nan = np.full((N, nz, nz), math.nan)
        return Prediction(False, rho, nans, nan_k, nan_k.copy(), means, seconds_nan, weight, timing.h, first.n)
    Re = np.array([_block_diag(other.R2, other.Ru) for other in controllers])[jc]  # (L, ne, ne)
    Phi1 = modes[0].Phi if Ls is None else None
    # the noise-driven part: Σ_{j+1} = Σ_i p_i (Φ_i Σ_j Φ_i' + H_i Re H_i' + W_i), periodic over the loop's cycle
    cs = sum(mm.probability * (mm.H @ Re @ np.swapaxes(mm.H, 1, 2) + mm.W) for mm in modes)
    assert isinstance(cs, np.ndarray)
    sigmas = _periodic_moments(Phi1, Ls, cs)
    F = _held_all(plants)[0][jp]  # (L, k + p, k + p)
    # the time averages: the integrals are linear in the start moments, so all the periods of one loop
    # add their moments first; then all the moment integrals of a part in one batched exponential
    M_sto = _block_diag(_block_diag(sigmas, np.zeros((p, p))), Re)
    starts: list[tuple[float, Array, float]] = []
    own = np.zeros((k + p, k + p))
    for mm in modes:
        starts += [(T, M, mm.probability) for T, M in _moment_starts(mm, M_sto, True)]
        own += mm.probability * sum((WW.sum(axis=0) for _, WW, _, _ in mm.pieces), np.zeros((k + p, k + p)))
    sto = (_integrals(F, starts) + own)[:k, :k] / (timing.h * L)
    # the forcing-driven part, random only through the timing, periodic over the whole cycle
    rows = np.array([values[j % len(values)] for j in range(N)])
    means = np.zeros((N, nz))
    seconds = np.zeros((N, nz, nz))
    det = np.zeros((k, k))
    if p and np.any(rows):
        means = _periodic_means(modes, rows)
        if Ls is None:  # one mode: deterministic, its second moment m m'
            seconds = means[:, :, None] * means[:, None, :]
        else:
            dcs = np.zeros((N, nz, nz))
            for mm in modes:
                g = np.einsum("jab,jb->ja", mm.Gam[np.arange(N) % L], rows)
                f = np.einsum("jab,jb->ja", mm.Phi[np.arange(N) % L], means)
                dcs += mm.probability * (f[:, :, None] * g[:, None, :] + g[:, :, None] * f[:, None, :])
                dcs += mm.probability * g[:, :, None] * g[:, None, :]
            seconds = _periodic_moments(None, Ls, dcs)
        joints = np.zeros((L, nz + p, nz + p))
        for j in range(L):
            idx = np.arange(j, N, L)
            m_j, r_j = means[idx], rows[idx]
            cross = m_j.T @ r_j
            joints[j] = np.block([[seconds[idx].sum(axis=0), cross], [cross.T, r_j.T @ r_j]])
        M_det = _block_diag(joints, np.zeros_like(Re))
        starts = []
        for mm in modes:
            starts += [(T, M, mm.probability) for T, M in _moment_starts(mm, M_det, False)]
        det = _integrals(F, starts)[:k, :k] / (timing.h * N)
    return Prediction(True, rho, sigmas, sto, det, means, seconds, weight, timing.h, first.n)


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
