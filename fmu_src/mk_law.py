"""The linearising control law (8)-(10), written once over an arithmetic.

:func:`control_law` is the only place the law is written.  It computes through an
arithmetic object ``A`` (the protocol :class:`Arithmetic`), and everything else is
derived from it:

* :func:`control_float64` — the law in Python floats, what ``cosim run`` computes by
  default: :func:`control_law` traced once, at import, by a recording arithmetic
  (:class:`_Trace`) and compiled into a straight-line function (one Python statement
  per operation, no method call), as fast as a law written by hand;
* ``mk_arith.control_in`` — the law in the onboard number formats (``Float64``,
  ``Float32``, ``Fixed``), which also count the operations (``ops_add``, ``ops_mul``,
  ``ops_trig``).

**Divisions.**  The law divides only by constants of the model: ``d`` (for the yaw
rate), ``g_b`` (B = g_b·I) and det H, which is ``h11·h22 - h12·h21 = 2(e/d)cos δ``
whatever θ (eq. 7).  It says so with ``A.divisor(exact, reciprocal)``: ``exact()``
computes the divisor at the sample as the formula writes it (det H from the sampled
H), ``reciprocal`` is its inverse computed once from the parameters
(:func:`reciprocals`); ``A.div(a, divisor)`` then divides.  The arithmetic decides
which it uses, and that is the only difference between its two kinds:

* the float64 law (:func:`control_float64`) divides by ``exact()``: IEEE division,
  correctly rounded — the law as written, with det H from the sampled matrix;
* the onboard arithmetics multiply by the reciprocal, as the MC68332 would (no FPU, and
  a division costs several multiplications): ``A.divisor`` gives the reciprocal as one
  of its constants, computes nothing at the sample, and ``A.div`` is a multiplication.

So the two agree to round-off (tested), and their operation counts are those of the
onboard code: a division by a model constant counts as one multiplication.

Plain Python, standard library only.
"""

from __future__ import annotations

import linecache
import math
import re
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, NamedTuple, Protocol, TypeVar

if TYPE_CHECKING:  # only the type: mk_model imports this module inside control(), at its first call
    from .mk_model import ControlLaw

__all__ = [
    "Arithmetic",
    "LawConstants",
    "Reciprocals",
    "control_float64",
    "control_law",
    "law_constants",
    "reciprocals",
]

Pair = tuple[float, float]
Reference = tuple[Pair, Pair, Pair]
N = TypeVar("N")  # a number of the arithmetic: float, or a fixed-point integer, or a trace node


class Arithmetic(Protocol[N]):
    """What :func:`control_law` computes with; ``N`` is the arithmetic's number type.

    ``neg`` counts as an addition in the onboard arithmetics (the MC68332's NEG costs an ADD).
    """

    def const(self, v: float) -> N:
        """A float (an input or a constant of the law) as a number of the arithmetic."""
        ...

    def value(self, a: N) -> float:
        """A number of the arithmetic as a float."""
        ...

    def add(self, a: N, b: N) -> N: ...
    def sub(self, a: N, b: N) -> N: ...
    def neg(self, a: N) -> N: ...
    def mul(self, a: N, b: N) -> N: ...

    def sin_cos(self, a: N) -> tuple[N, N]:
        """``(sin a, cos a)``: one sine/cosine pair."""
        ...

    def divisor(self, exact: Callable[[], N], reciprocal: float) -> N:
        """A model constant the law divides by: ``exact()`` at the sample, or ``const(reciprocal)``."""
        ...

    def div(self, a: N, by: N) -> N:
        """``a`` divided by a :meth:`divisor` (a multiplication if the divisor is a reciprocal)."""
        ...


class Reciprocals(NamedTuple):
    """The constants of (8) that the onboard code divides by, as reciprocals, and e/d."""

    inv_d: float  # 1/d [1/m]
    e_over_d: float  # e/d
    inv_det_h: float  # 1/det H = 1/(2(e/d)cos δ)
    inv_g_b: float  # 1/g_b [1/m]


def reciprocals(law: ControlLaw) -> Reciprocals:
    """``1/d``, ``e/d``, ``1/det H = 1/(2(e/d)cos δ)`` and ``1/g_b`` of a control law."""
    e_over_d = law.e / law.m.d
    return Reciprocals(1.0 / law.m.d, e_over_d, 1.0 / (2.0 * e_over_d * math.cos(law.delta)), 1.0 / law.m.g_b)


class LawConstants(NamedTuple):
    """Every constant :func:`control_law` uses, computed once from a :class:`~mk_model.ControlLaw`.

    Units: ``e``, ``d``, ``g_b`` in m, ``delta`` in rad, ``K0_*`` in 1/s², ``K1_*`` in 1/s,
    ``a``, ``b`` in kg·m², ``c_n`` in kg·m, ``f_n`` in kg·m²/s; ``inv_*`` their inverses.
    """

    e: float
    delta: float
    K0_1: float
    K0_2: float
    K1_1: float
    K1_2: float
    a: float  # M11 = M22
    b: float  # M12 = M21
    c_n: float  # the Coriolis coefficient of N
    minus_c_n: float  # -c_n: N's first row has -c_n (a constant, no negation at the sample)
    f_n: float  # the friction coefficient of N
    d: float
    g_b: float
    e_over_d: float
    inv_d: float
    inv_det_h: float
    inv_g_b: float


def law_constants(law: ControlLaw, inv: Reciprocals | None = None) -> LawConstants:
    """The constants of :func:`control_law` for ``law`` (reciprocals: ``inv``, default :func:`reciprocals`)."""
    inv = reciprocals(law) if inv is None else inv
    m = law.m
    return LawConstants(
        e=law.e,
        delta=law.delta,
        K0_1=law.K0_1,
        K0_2=law.K0_2,
        K1_1=law.K1_1,
        K1_2=law.K1_2,
        a=m.a,
        b=m.b,
        c_n=m.c_n,
        minus_c_n=-m.c_n,
        f_n=m.f_n,
        d=m.d,
        g_b=m.g_b,
        e_over_d=inv.e_over_d,
        inv_d=inv.inv_d,
        inv_det_h=inv.inv_det_h,
        inv_g_b=inv.inv_g_b,
    )


def control_law(
    A: Arithmetic[Any],
    k: LawConstants,
    x: float,
    y: float,
    theta: float,
    eta1: float,
    eta2: float,
    ref: Reference,
) -> tuple[Pair, Pair]:
    """The linearising torques (8) with the regulator (10), unsaturated, in the arithmetic ``A``.

    Parameters
    ----------
    A : Arithmetic
        The number format (module docstring: how it divides by the model's constants).
    k : LawConstants
        The law's constants (:func:`law_constants`).
    x, y : float
        Position of the axle centre [m].
    theta : float
        Heading [rad].
    eta1, eta2 : float
        Auxiliary wheel velocities (2) [m/s].
    ref : tuple
        ``(zeta_d, xi_d, dxi_d)`` of the reference (12)/(13) [m, m/s, m/s²].

    Returns
    -------
    tuple
        ``((u1, u2), (zeta1, zeta2))``: torques [N·m] and the control point (5) [m], as floats.

    Notes
    -----
    ``u = (H M⁻¹ B)⁻¹ (w - F) = B⁻¹ (M H⁻¹ (w - F0) + N)``, where ``F0`` is the part of
    ``F`` (6) that does not pass through ``M⁻¹``.  The order of the operations is the
    float64 law's since the project began: :func:`control_float64` gives, bit for bit,
    the torques ``cosim run`` always gave.
    """
    c = A.const
    (zd1, zd2), (xid1, xid2), (dxid1, dxid2) = ref
    x, y, theta, eta1, eta2 = c(x), c(y), c(theta), c(eta1), c(eta2)
    e = c(k.e)
    deta = A.sub(eta2, eta1)
    dtheta = A.div(deta, A.divisor(lambda: c(k.d), k.inv_d))  # the yaw rate (eta2 - eta1)/d
    v = A.add(eta1, eta2)
    st, ct = A.sin_cos(theta)
    sp, cp = A.sin_cos(A.add(theta, c(k.delta)))
    # the control point (5) and its velocity xi
    zeta1 = A.add(x, A.mul(e, cp))
    zeta2 = A.add(y, A.mul(e, sp))
    e_dtheta = A.mul(e, dtheta)
    xi1 = A.sub(A.mul(v, ct), A.mul(e_dtheta, sp))
    xi2 = A.add(A.mul(v, st), A.mul(e_dtheta, cp))
    # the regulator (10)
    w1 = A.sub(A.sub(c(dxid1), A.mul(c(k.K1_1), A.sub(xi1, c(xid1)))), A.mul(c(k.K0_1), A.sub(zeta1, c(zd1))))
    w2 = A.sub(A.sub(c(dxid2), A.mul(c(k.K1_2), A.sub(xi2, c(xid2)))), A.mul(c(k.K0_2), A.sub(zeta2, c(zd2))))
    # w - F0, with F0 = (-v·θ'·sin θ - e·θ'²·cos(θ+δ), v·θ'·cos θ - e·θ'²·sin(θ+δ)) the velocity terms of (6)
    v_dtheta = A.mul(v, dtheta)
    e_dtheta2 = A.mul(e_dtheta, dtheta)
    g1 = A.sub(w1, A.sub(A.mul(A.neg(v_dtheta), st), A.mul(e_dtheta2, cp)))
    g2 = A.sub(w2, A.sub(A.mul(v_dtheta, ct), A.mul(e_dtheta2, sp)))
    # q = H⁻¹ (w - F0): the wheel accelerations deta that produce w; H of (7)
    ed = c(k.e_over_d)
    es, ec = A.mul(ed, sp), A.mul(ed, cp)
    h11, h12, h21, h22 = A.add(ct, es), A.sub(ct, es), A.sub(st, ec), A.add(st, ec)
    det_h = A.divisor(lambda: A.sub(A.mul(h11, h22), A.mul(h12, h21)), k.inv_det_h)
    q1 = A.div(A.sub(A.mul(h22, g1), A.mul(h12, g2)), det_h)
    q2 = A.div(A.sub(A.mul(h11, g2), A.mul(h21, g1)), det_h)
    # u = B⁻¹ (M q + N)
    f_n = c(k.f_n)
    n1 = A.add(A.mul(A.mul(c(k.minus_c_n), eta2), deta), A.mul(f_n, eta1))
    n2 = A.add(A.mul(A.mul(c(k.c_n), eta1), deta), A.mul(f_n, eta2))
    a, b = c(k.a), c(k.b)
    g_b = A.divisor(lambda: c(k.g_b), k.inv_g_b)
    u1 = A.div(A.add(A.add(A.mul(a, q1), A.mul(b, q2)), n1), g_b)
    u2 = A.div(A.add(A.add(A.mul(b, q1), A.mul(a, q2)), n2), g_b)
    val = A.value
    return (val(u1), val(u2)), (val(zeta1), val(zeta2))


# -- the float64 law, derived from control_law ------------------------------------------------------


class _Node(str):
    """A value of the trace: the Python expression (a local name or a literal) that holds it."""

    __slots__ = ()


class _Trace:
    """An arithmetic that records each operation as a line of Python on floats, and divides.

    Every operation becomes ``tN = <expression>``; a divisor is computed at the sample
    (``exact()``) and divided by; sine and cosine are ``math``'s.
    """

    def __init__(self) -> None:
        self.lines: list[str] = []

    def _emit(self, expression: str) -> _Node:
        name = _Node(f"t{len(self.lines)}")
        self.lines.append(f"{name} = {expression}")
        return name

    def const(self, v: float) -> _Node:
        return v if isinstance(v, _Node) else _Node(repr(float(v)))  # an input, or a literal

    def value(self, a: _Node) -> _Node:
        return a

    def add(self, a: _Node, b: _Node) -> _Node:
        return self._emit(f"{a} + {b}")

    def sub(self, a: _Node, b: _Node) -> _Node:
        return self._emit(f"{a} - {b}")

    def neg(self, a: _Node) -> _Node:
        return self._emit(f"-{a}")

    def mul(self, a: _Node, b: _Node) -> _Node:
        return self._emit(f"{a} * {b}")

    def sin_cos(self, a: _Node) -> tuple[_Node, _Node]:
        return self._emit(f"_sin({a})"), self._emit(f"_cos({a})")

    def divisor(self, exact: Callable[[], _Node], reciprocal: float) -> _Node:
        return exact()

    def div(self, a: _Node, by: _Node) -> _Node:
        return self._emit(f"{a} / {by}")


_FILENAME = "<mk_law.control_float64: control_law traced in float64>"


def _float64_source() -> str:
    """The Python source of :func:`control_float64`: :func:`control_law` traced by :class:`_Trace`."""
    trace = _Trace()
    inputs = ("x", "y", "theta", "eta1", "eta2")
    ref_names = (("zd1", "zd2"), ("xid1", "xid2"), ("dxid1", "dxid2"))
    fields = [f"k_{name}" for name in LawConstants._fields]
    node: Any = _Node  # the trace runs the law on nodes where it expects floats
    k = LawConstants(*(node(name) for name in fields))
    ref: Any = tuple((node(a), node(b)) for a, b in ref_names)
    x, y, theta, eta1, eta2 = (node(name) for name in inputs)
    arithmetic: Any = trace  # its value() returns a node, not a float
    (u1, u2), (zeta1, zeta2) = control_law(arithmetic, k, x, y, theta, eta1, eta2, ref)
    used = set(re.findall(r"\w+", "\n".join(trace.lines)))
    unpack = ", ".join(name if name in used else "_" for name in fields)
    body = [
        f"({unpack}) = k",
        f"{', '.join(f'({a}, {b})' for a, b in ref_names)} = ref",
        *trace.lines,
        f"return ({u1}, {u2}), ({zeta1}, {zeta2})",
    ]
    head = f"def control_float64(k, {', '.join(inputs)}, ref):"
    return "\n    ".join([head, *body]) + "\n"


def _compile_float64() -> Callable[..., tuple[Pair, Pair]]:
    source = _float64_source()
    namespace: dict[str, Any] = {"_sin": math.sin, "_cos": math.cos}
    exec(compile(source, _FILENAME, "exec"), namespace)
    linecache.cache[_FILENAME] = (len(source), None, source.splitlines(keepends=True), _FILENAME)  # tracebacks
    function: Callable[..., tuple[Pair, Pair]] = namespace["control_float64"]
    function.__module__ = __name__
    return function


control_float64 = _compile_float64()
control_float64.__doc__ = """:func:`control_law` in Python floats, dividing by the model's constants.

``control_float64(k, x, y, theta, eta1, eta2, ref) -> ((u1, u2), (zeta1, zeta2))``, with
``k`` from :func:`law_constants` and the arguments and units of :func:`control_law`.
Derived at import: :func:`control_law` traced by a recording arithmetic and compiled to
one statement per operation (``mk_law._float64_source()`` returns its source).
"""
