"""Tier (a): the control law written once (``fmu_src.mk_law``), and the forms derived from it."""

from __future__ import annotations

import math
import random
import re
import struct
from collections.abc import Callable

import pytest

from fmu_src import mk_arith as ar
from fmu_src import mk_law
from fmu_src import mk_model as mk

LAWS = [
    mk.ControlLaw(mk.coefficients(mk.PAPER_ROBOT), **mk.PAPER_CONTROLLER._asdict()),
    mk.ControlLaw(
        mk.coefficients(mk.PAPER_ROBOT._replace(alpha=0.2, k1=0.3)),
        **mk.PAPER_CONTROLLER._replace(e=-0.15, delta=0.4, K0_2=3.0, K1_1=7.0)._asdict(),
    ),
]


class _Divide:
    """IEEE float64 written with Python's operators, dividing by the divisor computed at the sample.

    Independent of the trace that derives ``control_float64``: it runs each operation of
    ``control_law`` as the law calls it.
    """

    def const(self, v: float) -> float:
        return v

    def value(self, a: float) -> float:
        return a

    def add(self, a: float, b: float) -> float:
        return a + b

    def sub(self, a: float, b: float) -> float:
        return a - b

    def neg(self, a: float) -> float:
        return -a

    def mul(self, a: float, b: float) -> float:
        return a * b

    def sin_cos(self, a: float) -> tuple[float, float]:
        return math.sin(a), math.cos(a)

    def divisor(self, exact: Callable[[], float], reciprocal: float) -> float:
        return exact()

    def div(self, a: float, by: float) -> float:
        return a / by


def _cases(n: int, seed: int) -> list[tuple[list[float], tuple]]:
    rng = random.Random(seed)
    cases = []
    for i in range(n):
        state = [rng.uniform(-1.5, 1.5), rng.uniform(-1.5, 1.5), rng.uniform(-7, 7), rng.uniform(-1, 1)]
        state.append(state[3] if i % 7 == 0 else rng.uniform(-1, 1))  # eta1 = eta2 too: no yaw rate
        ref = mk.circle(rng.uniform(0, 30)) if i % 2 else mk.lissajous(rng.uniform(0, 200))
        cases.append((state, ref))
    return cases


def _bits(values: tuple[float, ...]) -> bytes:
    return struct.pack(f"<{len(values)}d", *values)


@pytest.mark.parametrize("law", LAWS)
def test_the_compiled_float64_law_runs_control_law_operation_for_operation(law: mk.ControlLaw) -> None:
    """control_float64 (the trace, compiled) and control_law run operation by operation in IEEE float64.

    The same operations on the same operands in IEEE arithmetic give the same bits, so any
    difference is an operation the trace lost, reordered or changed: equal to the bit (zeros' signs too).
    """
    k = mk_law.law_constants(law)
    for state, ref in _cases(500, seed=5):
        (u1, u2), (z1, z2) = mk_law.control_float64(k, *state, ref)
        (v1, v2), (w1, w2) = mk_law.control_law(_Divide(), k, *state, ref)
        assert _bits((u1, u2, z1, z2)) == _bits((v1, v2, w1, w2))


def test_mk_model_control_is_the_float64_law_of_each_law_given() -> None:
    """mk_model.control keeps the constants of the latest law: alternating laws must not mix them up."""
    (state, ref), *_ = _cases(1, seed=2)
    expected = [mk_law.control_float64(mk_law.law_constants(law), *state, ref) for law in LAWS]
    assert expected[0] != expected[1]
    for _ in range(2):
        assert [mk.control(law, *state, ref) for law in LAWS] == expected


def _operations(source: str) -> dict[str, int]:
    """The operations of the compiled law's source, one per statement ``tN = ...``."""
    ops = {"add": 0, "mul": 0, "div": 0, "sin": 0, "cos": 0}
    for line in source.splitlines():
        found = re.fullmatch(r"\s*t\d+ = (.*)", line)
        if found is None:
            continue
        expression = found[1]
        if expression.startswith("_sin("):
            ops["sin"] += 1
        elif expression.startswith("_cos("):
            ops["cos"] += 1
        elif expression.startswith("-") or " + " in expression or " - " in expression:
            ops["add"] += 1
        elif " * " in expression:
            ops["mul"] += 1
        else:
            assert " / " in expression, line
            ops["div"] += 1
    return ops


def test_the_float64_form_and_the_counted_form_are_the_same_operations_but_the_divisions() -> None:
    """One law, two ways to divide by a model constant (mk_law's docstring), and nothing else differs.

    The counting arithmetic multiplies by a reciprocal where the float64 law divides: the 5
    divisions (yaw rate, q1, q2, u1, u2) are 5 of its multiplications; and it does not compute
    det H = h11*h22 - h12*h21 at the sample (2 multiplications and 1 subtraction in float64).
    """
    counted = ar.operation_counts()
    float64 = _operations(mk_law._float64_source())
    assert float64 == {"add": counted.add + 1, "mul": counted.mul - 5 + 2, "div": 5, "sin": 2, "cos": 2}
    assert counted.trig == 2  # a sine/cosine pair of theta and one of theta + delta


def test_operation_counts_of_the_law_by_hand() -> None:
    # counted by hand in mk_law.control_law, a negation as an addition:
    # adds: deta, v, theta + delta, zeta (2), xi (2), w (2 x 4), w - F0 (3 with the negation, 2),
    #       H (4), the numerators of q (2), N (2), M q + N (2 x 2)                         = 32
    # muls: yaw rate, e cos/sin (2), e*dtheta, xi (4), w (2 x 2), v*dtheta, e*dtheta^2, F0 (4),
    #       (e/d) sin/cos (2), q (2 x 3 with 1/det H), N (2 x 3), u (2 x 3 with 1/g_b)     = 38
    # trigs: sin/cos of theta and of theta + delta                                            = 2
    assert ar.operation_counts() == (32, 38, 2)


def test_law_constants_are_the_laws() -> None:
    law = LAWS[1]
    k = mk_law.law_constants(law)
    inv = mk_law.reciprocals(law)
    gains = {name: value for name, value in law._asdict().items() if name != "m"}
    assert {name: getattr(k, name) for name in gains} == gains
    model = {name: getattr(law.m, name) for name in ("a", "b", "c_n", "f_n", "d", "g_b")}
    assert {name: getattr(k, name) for name in model} == model
    assert k.minus_c_n == -law.m.c_n
    assert {name: getattr(k, name) for name in inv._fields} == inv._asdict()
    # the reciprocal of det H from the parameters is the inverse of the det H the float64 law computes
    (h11, h12), (h21, h22) = mk.decoupling_matrix(0.7, law.e, law.delta, law.m.d)
    assert k.inv_det_h * (h11 * h22 - h12 * h21) == pytest.approx(1.0, rel=1e-14)  # a few roundings of ~1


def test_a_failure_in_the_compiled_law_points_at_its_source_line() -> None:
    k = mk_law.law_constants(LAWS[0])._replace(d=0.0)  # the yaw rate divides by d
    with pytest.raises(ZeroDivisionError) as info:
        mk_law.control_float64(k, 0.0, 0.0, 0.0, 0.1, 0.2, mk.circle(0.0))
    frame = info.traceback[-1]
    assert frame.path == "<mk_law.control_float64: control_law traced in float64>"
    assert "/ k_d" in str(frame.statement)
