"""The control law (8)-(10) in the number formats of an onboard computer, with operation counts.

The MK robot's computer, a Motorola MC68332, has a 32-bit integer core and no
floating-point unit.  The law is written once, over an arithmetic
(``mk_law.control_law``); :func:`control_in` evaluates it in one of these:

* :class:`Float64` — Python floats (round-off aside, the float64 law ``mk_law.control_float64``);
* :class:`Float32` — every result rounded to IEEE single precision;
* :class:`Fixed` — two's complement integers with ``word`` bits of which
  ``frac`` are fraction bits: products rounded to nearest (half up) and shifted
  back, every result saturated to the word; each saturation is counted as an
  overflow.  Sine and cosine by CORDIC in rotation mode (Volder, "The CORDIC
  trigonometric computing technique", IRE Trans. Electronic Computers, 1959)
  with ``frac`` iterations, after reducing the angle to [-π/2, π/2] with exact
  integer arithmetic.

The divisions of (8) are by constants of the model (d, g_b and det H =
2(e/d)cos δ), so, as onboard, all three multiply by reciprocals computed once
(``mk_law``'s ``divisor``/``div``; the float64 law divides instead).  Each
arithmetic object counts its additions (a negation is one), multiplications and
sine/cosine pairs; :func:`operation_counts` gives them for one control step and
:func:`execution_time` turns counts into an estimate for a given clock.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from typing import NamedTuple

from .mk_law import Reciprocals, control_law, law_constants, reciprocals
from .mk_model import PAPER_CONTROLLER, PAPER_ROBOT, ControlLaw, Pair, circle, coefficients
from .mk_variables import ARITHMETIC

__all__ = [
    "ARITHMETIC",
    "Fixed",
    "Float32",
    "Float64",
    "OperationCounts",
    "Reciprocals",
    "control_in",
    "cycles",
    "execution_time",
    "operation_counts",
    "reciprocals",
]


class Float64:
    """Python floats, with operation counts; divides by a model constant by multiplying by its reciprocal."""

    def __init__(self) -> None:
        self.adds = self.muls = self.trigs = self.overflows = 0

    def reset(self) -> None:
        """Zero the operation and overflow counts (before each control step)."""
        self.adds = self.muls = self.trigs = self.overflows = 0

    def const(self, v: float) -> float:
        return v

    def value(self, a: float) -> float:
        return a

    def add(self, a: float, b: float) -> float:
        self.adds += 1
        return a + b

    def sub(self, a: float, b: float) -> float:
        self.adds += 1
        return a - b

    def neg(self, a: float) -> float:
        return self.sub(self.const(0.0), a)

    def mul(self, a: float, b: float) -> float:
        self.muls += 1
        return a * b

    def sin_cos(self, a: float) -> tuple[float, float]:
        self.trigs += 1
        return math.sin(a), math.cos(a)

    def divisor(self, exact: Callable[[], float], reciprocal: float) -> float:
        """The reciprocal of a model constant, computed once (``exact`` is not evaluated)."""
        return self.const(reciprocal)

    def div(self, a: float, by: float) -> float:
        """``a`` times the reciprocal ``by`` from :meth:`divisor`: one multiplication."""
        return self.mul(a, by)


_F32 = struct.Struct("f")


def _f32(v: float) -> float:
    try:
        return _F32.unpack(_F32.pack(v))[0]
    except OverflowError:  # beyond the single-precision range
        return math.copysign(math.inf, v)


class Float32(Float64):
    """IEEE single precision: inputs, constants and every result rounded to float32."""

    def const(self, v: float) -> float:
        return _f32(v)

    def add(self, a: float, b: float) -> float:
        return _f32(super().add(a, b))

    def sub(self, a: float, b: float) -> float:
        return _f32(super().sub(a, b))

    def mul(self, a: float, b: float) -> float:
        return _f32(super().mul(a, b))

    def sin_cos(self, a: float) -> tuple[float, float]:
        s, c = super().sin_cos(a)
        return _f32(s), _f32(c)


class Fixed(Float64):
    """Two's complement fixed point, ``word`` bits with ``frac`` fraction bits, saturating.

    Values are Python ints ``round(v·2^frac)`` limited to
    ``[-2^(word-1), 2^(word-1) - 1]``.
    """

    def __init__(self, word: int, frac: int) -> None:
        super().__init__()
        if not 0 <= frac <= word - 3 <= 61:
            raise ValueError(f"fixed point word = {word}, frac = {frac}: need 0 <= frac <= word - 3 <= 61")
        self.word, self.frac = word, frac
        self.lo, self.hi = -(1 << (word - 1)), (1 << (word - 1)) - 1
        self._half = 1 << (frac - 1) if frac else 0
        n = frac  # CORDIC iterations: one per fraction bit
        self._atan = [self.const(math.atan(2.0**-i)) for i in range(n)]
        gain = 1.0
        for i in range(n):
            gain /= math.sqrt(1.0 + 2.0 ** (-2 * i))
        self._gain = self.const(gain)
        self._pi = self.const(math.pi)
        self._half_pi = self.const(math.pi / 2)  # all these fit: word - frac >= 3 bits hold |v| < 4

    def _sat(self, v: int) -> int:
        if v > self.hi:
            self.overflows += 1
            return self.hi
        if v < self.lo:
            self.overflows += 1
            return self.lo
        return v

    def const(self, v: float) -> int:  # type: ignore[override]
        scaled = v * (1 << self.frac)  # inf for |v| near the float range: round() would raise
        if not math.isfinite(scaled):
            self.overflows += 1
            return self.hi if v > 0 else self.lo
        return self._sat(round(scaled))

    def value(self, a: int) -> float:  # type: ignore[override]
        return a / (1 << self.frac)

    def add(self, a: int, b: int) -> int:  # type: ignore[override]
        self.adds += 1
        return self._sat(a + b)

    def sub(self, a: int, b: int) -> int:  # type: ignore[override]
        self.adds += 1
        return self._sat(a - b)

    def mul(self, a: int, b: int) -> int:  # type: ignore[override]
        self.muls += 1
        return self._sat((a * b + self._half) >> self.frac)

    def sin_cos(self, a: int) -> tuple[int, int]:  # type: ignore[override]
        self.trigs += 1
        pi, two_pi = self._pi, 2 * self._pi
        z = (a + pi) % two_pi - pi  # exact: integers
        sign = 1
        if z > self._half_pi:
            z, sign = z - pi, -1
        elif z < -self._half_pi:
            z, sign = z + pi, -1
        x, y = self._gain, 0
        for i, t in enumerate(self._atan):
            if z >= 0:
                x, y, z = x - (y >> i), y + (x >> i), z - t
            else:
                x, y, z = x + (y >> i), y - (x >> i), z + t
        return self._sat(sign * y), self._sat(sign * x)


def control_in(
    A: Float64,
    law: ControlLaw,
    inv: Reciprocals,
    x: float,
    y: float,
    theta: float,
    eta1: float,
    eta2: float,
    ref: tuple[Pair, Pair, Pair],
) -> tuple[Pair, Pair]:
    """``mk_law.control_law`` in the arithmetic ``A``, reciprocals ``inv``: ``((u1, u2), (zeta1, zeta2))``."""
    return control_law(A, law_constants(law, inv), x, y, theta, eta1, eta2, ref)


class OperationCounts(NamedTuple):
    """Operations of one control step: additions (negations included), multiplications, sine/cosine pairs."""

    add: int
    mul: int
    trig: int


def operation_counts() -> OperationCounts:
    """The operations of one step of the law, counted by :class:`Float64`.

    The law is straight-line code: the same operations at every sample, whatever the
    numbers, so one step with the paper's constants counts them all.
    """
    counter = Float64()
    k = law_constants(ControlLaw(coefficients(PAPER_ROBOT), **PAPER_CONTROLLER._asdict()))
    control_law(counter, k, 0.0, 0.0, 0.0, 0.0, 0.0, circle(0.0))
    return OperationCounts(counter.adds, counter.muls, counter.trigs)


def execution_time(
    A: Float64 | OperationCounts, clock_hz: float, cycles_add: int, cycles_mul: int, cycles_trig: int
) -> float:
    """Estimated time [s] of the operations counted (by ``A``, or ``A`` the counts), at ``clock_hz`` [Hz].

    ``cycles_*``: clock cycles per addition, multiplication and sine/cosine pair.
    """
    return cycles(A, cycles_add, cycles_mul, cycles_trig) / clock_hz


def cycles(A: Float64 | OperationCounts, cycles_add: int, cycles_mul: int, cycles_trig: int) -> int:
    """Clock cycles of the operations counted (by ``A``, or ``A`` the counts), at the given cost of each."""
    counts = A if isinstance(A, OperationCounts) else OperationCounts(A.adds, A.muls, A.trigs)
    return counts.add * cycles_add + counts.mul * cycles_mul + counts.trig * cycles_trig
