"""Cost of one call of the control law (8)-(10), before and after it was written once, in one run.

    python benchmarks/bench_law.py [--repeat N] [--calls N]

Prints, side by side, the cost per call [µs] of:

* ``before``: the float64 law written by hand, as ``mk_model.control`` was up to commit f61b9a7
  (copied below, frozen: the baseline);
* ``control_float64``: the law written once (``mk_law.control_law``), traced and compiled at
  import — what ``MKRobotController`` calls at each sample, its constants computed once;
* ``mk_model.control``: its thin name, which takes a ``ControlLaw``;
* ``operator arithmetic``: ``control_law`` through an arithmetic whose methods are the
  ``operator`` module's functions (no counting: the price of a method call per operation);
* ``Float64 counting``: ``control_law`` through ``mk_arith.Float64`` (operation counts,
  reciprocals), the way the onboard number formats run it.

Each variant runs ``--calls`` calls per repetition, the variants interleaved, ``--repeat``
repetitions; the minimum is the stablest figure on a noisy machine.  The last column says
whether a variant gives the baseline's torques (``==``; the counting arithmetic multiplies by
reciprocals where the others divide, so it may differ by round-off).
"""

from __future__ import annotations

import argparse
import math
import operator
import time
from collections.abc import Callable
from typing import Any

from fmu_src import mk_arith, mk_law
from fmu_src import mk_model as mk

Pair = tuple[float, float]


def before(law: mk.ControlLaw, x: float, y: float, theta: float, eta1: float, eta2: float, ref: Any) -> Any:
    """``mk_model.control`` as written by hand up to commit f61b9a7 (frozen here as the baseline)."""
    m = law.m
    (zd1, zd2), (xid1, xid2), (dxid1, dxid2) = ref
    e, dl = law.e, law.delta
    dtheta = (eta2 - eta1) / m.d
    v = eta1 + eta2
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(theta + dl), math.sin(theta + dl)
    zeta1, zeta2 = x + e * cp, y + e * sp
    xi1 = v * ct - e * dtheta * sp
    xi2 = v * st + e * dtheta * cp
    w1 = dxid1 - law.K1_1 * (xi1 - xid1) - law.K0_1 * (zeta1 - zd1)
    w2 = dxid2 - law.K1_2 * (xi2 - xid2) - law.K0_2 * (zeta2 - zd2)
    g1 = w1 - (-v * dtheta * st - e * dtheta * dtheta * cp)
    g2 = w2 - (v * dtheta * ct - e * dtheta * dtheta * sp)
    es, ec = e / m.d * sp, e / m.d * cp
    h11, h12, h21, h22 = ct + es, ct - es, st - ec, st + ec
    det_h = h11 * h22 - h12 * h21
    q1 = (h22 * g1 - h12 * g2) / det_h
    q2 = (h11 * g2 - h21 * g1) / det_h
    deta = eta2 - eta1
    n1 = -m.c_n * eta2 * deta + m.f_n * eta1
    n2 = m.c_n * eta1 * deta + m.f_n * eta2
    u1 = (m.a * q1 + m.b * q2 + n1) / m.g_b
    u2 = (m.b * q1 + m.a * q2 + n2) / m.g_b
    return (u1, u2), (zeta1, zeta2)


def _sin_cos(a: float) -> tuple[float, float]:
    return math.sin(a), math.cos(a)


class OperatorArithmetic:
    """Plain floats through the ``operator`` module's functions, dividing: no counting."""

    add, sub, neg, mul, div = operator.add, operator.sub, operator.neg, operator.mul, operator.truediv
    sin_cos = staticmethod(_sin_cos)

    @staticmethod
    def const(v: float) -> float:
        return v

    @staticmethod
    def value(a: float) -> float:
        return a

    @staticmethod
    def divisor(exact: Callable[[], float], reciprocal: float) -> float:
        return exact()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=9)
    parser.add_argument("--calls", type=int, default=20_000)
    args = parser.parse_args()

    law = mk.ControlLaw(mk.coefficients(mk.PAPER_ROBOT._replace(alpha=0.1)), **mk.PAPER_CONTROLLER._asdict())
    k = mk_law.law_constants(law)
    inv = mk_law.reciprocals(law)
    state = (0.31, -0.12, 0.7, 0.21, 0.35)
    ref = mk.circle(3.3)
    ops = OperatorArithmetic()
    counter = mk_arith.Float64()

    def counting() -> Any:
        counter.reset()
        return mk_arith.control_in(counter, law, inv, *state, ref)

    variants: dict[str, Callable[[], Any]] = {
        "before (hand-written, f61b9a7)": lambda: before(law, *state, ref),
        "control_float64 (traced, compiled)": lambda: mk_law.control_float64(k, *state, ref),
        "mk_model.control (its thin name)": lambda: mk.control(law, *state, ref),
        "control_law, operator arithmetic": lambda: mk_law.control_law(ops, k, *state, ref),
        "control_law, Float64 counting": counting,
    }
    baseline = variants["before (hand-written, f61b9a7)"]()
    best = dict.fromkeys(variants, math.inf)
    for _ in range(args.repeat):
        for name, call in variants.items():
            t0 = time.perf_counter()
            for _ in range(args.calls):
                call()
            best[name] = min(best[name], (time.perf_counter() - t0) / args.calls)
    base = best["before (hand-written, f61b9a7)"]
    print(f"cost of one call of the law: best of {args.repeat} interleaved runs of {args.calls} calls")
    print(f"{'variant':38} {'us/call':>8} {'vs before':>9}  same torques as before")
    for name, call in variants.items():
        same = "yes" if call() == baseline else "no"
        print(f"{name:38} {best[name] * 1e6:8.3f} {best[name] / base:9.2f}  {same}")


if __name__ == "__main__":
    main()
