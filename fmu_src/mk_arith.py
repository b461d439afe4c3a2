"""The control law (8)-(10) in the number formats of an onboard computer, with operation counts.

The MK robot's computer, a Motorola MC68332, has a 32-bit integer core and no
floating-point unit.  :func:`control_in` evaluates the same law as
:func:`mk_model.control` through an arithmetic object:

* :class:`Float64` — Python floats (round-off aside, the law of ``mk_model``);
* :class:`Float32` — every result rounded to IEEE single precision;
* :class:`Fixed` — two's complement integers with ``word`` bits of which
  ``frac`` are fraction bits: products rounded to nearest (half up) and shifted
  back, every result saturated to the word; each saturation is counted as an
  overflow.  Sine and cosine by CORDIC in rotation mode (Volder, "The CORDIC
  trigonometric computing technique", IRE Trans. Electronic Computers, 1959)
  with ``frac`` iterations, after reducing the angle to [-π/2, π/2] with exact
  integer arithmetic.

The divisions of (8) are by constants of the model (d, g_b and det H =
2(e/d)cos δ), so, as onboard, they are multiplications by reciprocals computed
once.  Each arithmetic object counts its additions, multiplications and
sine/cosine pairs; :func:`execution_time` turns the counts into an estimate for
a given clock.
"""

from __future__ import annotations

import math
import struct
from typing import NamedTuple

from .mk_model import ControlLaw, Pair
from .mk_variables import ARITHMETIC

__all__ = [
    "ARITHMETIC",
    "Fixed",
    "Float32",
    "Float64",
    "Reciprocals",
    "control_in",
    "execution_time",
    "reciprocals",
]


class Float64:
    """Python floats, with operation counts."""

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

    def mul(self, a: float, b: float) -> float:
        self.muls += 1
        return a * b

    def sin_cos(self, a: float) -> tuple[float, float]:
        self.trigs += 1
        return math.sin(a), math.cos(a)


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


class Reciprocals(NamedTuple):
    """The constants of (8) that the onboard code divides by, as reciprocals."""

    inv_d: float
    e_over_d: float
    inv_det_h: float
    inv_g_b: float


def reciprocals(law: ControlLaw) -> Reciprocals:
    """``1/d``, ``e/d``, ``1/det H = 1/(2(e/d)cos δ)`` and ``1/g_b`` of a control law."""
    e_over_d = law.e / law.m.d
    return Reciprocals(1.0 / law.m.d, e_over_d, 1.0 / (2.0 * e_over_d * math.cos(law.delta)), 1.0 / law.m.g_b)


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
    """:func:`mk_model.control` in the arithmetic ``A``: ``((u1, u2), (zeta1, zeta2))`` as floats."""
    c = A.const
    m = law.m
    (zd1, zd2), (xid1, xid2), (dxid1, dxid2) = ref
    x, y, theta, eta1, eta2 = c(x), c(y), c(theta), c(eta1), c(eta2)
    e = c(law.e)
    deta = A.sub(eta2, eta1)
    dtheta = A.mul(deta, c(inv.inv_d))
    v = A.add(eta1, eta2)
    st, ct = A.sin_cos(theta)
    sp, cp = A.sin_cos(A.add(theta, c(law.delta)))
    zeta1 = A.add(x, A.mul(e, cp))
    zeta2 = A.add(y, A.mul(e, sp))
    e_dtheta = A.mul(e, dtheta)
    xi1 = A.sub(A.mul(v, ct), A.mul(e_dtheta, sp))
    xi2 = A.add(A.mul(v, st), A.mul(e_dtheta, cp))
    w1 = A.sub(A.sub(c(dxid1), A.mul(c(law.K1_1), A.sub(xi1, c(xid1)))), A.mul(c(law.K0_1), A.sub(zeta1, c(zd1))))
    w2 = A.sub(A.sub(c(dxid2), A.mul(c(law.K1_2), A.sub(xi2, c(xid2)))), A.mul(c(law.K0_2), A.sub(zeta2, c(zd2))))
    v_dtheta = A.mul(v, dtheta)
    e_dtheta2 = A.mul(e_dtheta, dtheta)
    # w - F0, with F0 the velocity terms of (6)
    g1 = A.add(A.add(w1, A.mul(v_dtheta, st)), A.mul(e_dtheta2, cp))
    g2 = A.add(A.sub(w2, A.mul(v_dtheta, ct)), A.mul(e_dtheta2, sp))
    # q = H⁻¹ (w - F0)
    ed = c(inv.e_over_d)
    es, ec = A.mul(ed, sp), A.mul(ed, cp)
    h11, h12, h21, h22 = A.add(ct, es), A.sub(ct, es), A.sub(st, ec), A.add(st, ec)
    inv_det = c(inv.inv_det_h)
    q1 = A.mul(A.sub(A.mul(h22, g1), A.mul(h12, g2)), inv_det)
    q2 = A.mul(A.sub(A.mul(h11, g2), A.mul(h21, g1)), inv_det)
    # u = B⁻¹ (M q + N)
    c_n, f_n = c(m.c_n), c(m.f_n)
    n1 = A.add(A.mul(A.mul(c_n, A.sub(c(0.0), eta2)), deta), A.mul(f_n, eta1))
    n2 = A.add(A.mul(A.mul(c_n, eta1), deta), A.mul(f_n, eta2))
    a, b, inv_g = c(m.a), c(m.b), c(inv.inv_g_b)
    u1 = A.mul(A.add(A.add(A.mul(a, q1), A.mul(b, q2)), n1), inv_g)
    u2 = A.mul(A.add(A.add(A.mul(b, q1), A.mul(a, q2)), n2), inv_g)
    val = A.value
    return (val(u1), val(u2)), (val(zeta1), val(zeta2))


def execution_time(A: Float64, clock_hz: float, cycles_add: int, cycles_mul: int, cycles_trig: int) -> float:
    """Estimated time [s] of the operations ``A`` counted, at ``clock_hz`` with the given cycle costs."""
    return (A.adds * cycles_add + A.muls * cycles_mul + A.trigs * cycles_trig) / clock_hz
