"""Hostile parameter values: every number either runs or is rejected with one line, and nothing crashes.

Tier (c), the real FMUs in this process: PythonFMU 0.7.0 turns a Python exception
escaping a callback into fmi2Fatal and then frees its objects twice, so a value
that made the FMUs' Python raise crashed the process, then or at a later garbage
collection.  The property test draws any Real or Integer parameter of either FMU
(read from the built FMUs) from the whole number range and runs the system in
this one process; afterwards a normal run must still give the reference result.
"""

from __future__ import annotations

import gc
import math
import re
import subprocess
import sys
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import pytest
from fmpy import read_model_description
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from reference import monolithic

from cosim.config import EXCHANGES, ConfigError, RunConfig
from cosim.experiment import run

DT = 0.01  # base step of every run here [s]; the controller's Ts is this step
STOP = 0.1  # ten base steps: long enough for every onboard effect (odometry, delay, jitter) to act
#: Hypothesis examples of the property test; measured 2-core runtime in the module's report below.
EXAMPLES = 300


class Param(NamedTuple):
    instance: str
    name: str
    type: str  # "Real" or "Integer"
    start: float


def _parameters(fmus: dict[str, Path]) -> list[Param]:
    """Every parameter of both FMUs, from their model descriptions."""
    params = []
    for instance, path in fmus.items():
        for v in read_model_description(str(path)).modelVariables:
            if v.causality == "parameter":
                assert v.type in ("Real", "Integer"), f"{instance}.{v.name} is a {v.type}: draw it too"
                params.append(Param(instance, v.name, v.type, float(v.start)))
    return params


def _around(x: float) -> tuple[float, float, float]:
    """``x`` and the floats next to it on both sides: just inside and just outside a limit."""
    return math.nextafter(x, -math.inf), x, math.nextafter(x, math.inf)


MAX = sys.float_info.max
TINY = 5e-324  # the smallest subnormal
#: Values that break arithmetic: zeros, subnormals, the largest finite, non-finite, squares that overflow.
EDGE_REALS = (
    0.0,
    -0.0,
    TINY,
    -TINY,
    sys.float_info.min,
    -sys.float_info.min,
    MAX,
    -MAX,
    math.inf,
    -math.inf,
    math.nan,
    1e-300,
    1e300,
    -1e300,
    1e200,
    1e-200,
    1.4e154,  # its square overflows
    1e-160,  # its square is subnormal
    2.0**53 + 1,
)
EDGE_INTS = (0, 1, -1, 2**31 - 1, -(2**31), 2**31, -(2**31) - 1, 2**63, -(2**63) - 1, 10**30, 10**400)
#: Documented limits (README tables) and the values on and just on either side of them.
REAL_LIMITS: dict[str, tuple[float, ...]] = {
    "delay": _around(0.0) + _around(DT),  # 0 <= delay <= Ts
    "jitter": _around(0.0) + _around(DT),  # 0 <= jitter < Ts
    "delta": _around(math.pi / 2) + _around(-math.pi / 2) + _around(math.acos(1e-9)),  # |cos delta| >= 1e-9
    "e": _around(0.0),
    "k1": _around(0.0),  # >= 0
    "h_max": _around(0.0) + _around(STOP / 1e7) + (STOP / 1e7 / 2,),  # the internal-step bound (stop - 0)/1e7
    **{n: _around(0.0) for n in ("R", "d", "l", "lc", "rc", "mc", "mo", "mk", "u_max", "clock_hz")},
}
INT_LIMITS: dict[str, tuple[int, ...]] = {
    "dac_bits": (-1, 0, 1, 2, 32, 33),
    "word_length": (2, 3, 64, 65),
    "fraction_length": (-1, 0, 13, 29, 30, 61, 62),
    "velocity_window": (1, 2, 3),
    "encoder_counts": (-1, 0, 1),
    "trajectory": (0, 1, 2, 3),
    **{n: (-1, 0, 1, 2, 3) for n in ("feedback", "velocity_estimator", "jitter_distribution", "arithmetic")},
    **{n: (-1, 0) for n in ("cycles_add", "cycles_mul", "cycles_trig")},
}
#: Onboard configurations the hostile values are added to, so that they reach every code path.
MODES: tuple[dict[str, dict[str, float | int]], ...] = (
    {},
    {"controller": {"feedback": 1}},
    {"controller": {"feedback": 1, "velocity_estimator": 1, "encoder_counts": 1024}},
    {"controller": {"arithmetic": 1}},
    {"controller": {"arithmetic": 2}},
    {"controller": {"arithmetic": 2, "word_length": 64, "fraction_length": 61}},
    {"controller": {"dac_bits": 32}},
    {"controller": {"delay": 0.004, "jitter": 0.003, "jitter_distribution": 1}},
    # discrete-time unstable at 10 ms (as in test_master): the state overflows at t = 0.07 s, a failed run
    {"controller": {"K1_1": 1e4, "K1_2": 1e4, "u_max": 1e300}, "plant": {"u_max": 1e300}},
)


def _scaled(start: float, k: int) -> float:
    """``start·2^k``, inf where it overflows: the default moved across the whole exponent range."""
    try:
        return math.ldexp(start if start else 1.0, k)
    except OverflowError:
        return math.copysign(math.inf, start)


def _values(p: Param) -> st.SearchStrategy[float | int]:
    if p.type == "Real":
        return st.one_of(
            st.floats(),  # the whole range: subnormals, huge values, +-0, +-inf, nan
            st.sampled_from(EDGE_REALS + REAL_LIMITS.get(p.name, ())),
            st.integers(-1100, 1100).map(lambda k: _scaled(p.start, k)),
            st.integers(),  # a Python int for a Real (10**400 does not fit a float)
        )
    return st.one_of(
        st.integers(-(2**31), 2**31 - 1),
        st.integers(),  # beyond int32
        st.integers(-70, 70),  # around the bit counts and codes
        st.sampled_from(EDGE_INTS + INT_LIMITS.get(p.name, ())),
        st.floats(),  # the CLI passes numbers as floats: 8.0 is 8, 8.5 is not an integer
    )


def test_the_limits_name_parameters_of_the_fmus(fmus: dict[str, Path]) -> None:
    """The hand-written limit values must not silently miss a renamed parameter."""
    names = {p.name for p in _parameters(fmus)}
    assert set(REAL_LIMITS) | set(INT_LIMITS) <= names
    assert {n for mode in MODES for values in mode.values() for n in values} <= names


def _one_line(message: str | None) -> bool:
    return bool(message) and "\n" not in message and "\r" not in message  # type: ignore[operator]


_NAMED = re.compile(r"^(plant|controller)\.(\w+)( = | is )")


def _check_outcome(config_kw: dict[str, Any], fmus: dict[str, Path]) -> str:
    """Run one configuration; the outcome must be ok, failed with one line, or a one-line ConfigError."""
    given_names = {(i, n) for i, values in config_kw["parameters"].items() for n in values}
    try:
        result = run(RunConfig(**config_kw), fmus)
    except ConfigError as err:
        message = str(err)
        assert _one_line(message), message
        named = _NAMED.match(message)
        assert named is not None, f"the rejection names no parameter: {message}"
        assert (named[1], named[2]) in given_names, f"it names a parameter not set: {message}"
        return "rejected"
    sim = result.simulation
    assert sim.status in ("ok", "failed")
    if sim.status == "ok":
        assert sim.message is None
        assert len(sim.data) == round(STOP / DT) + 1
        return "ok"
    message = sim.message
    assert _one_line(message), message
    assert re.match(r"^(plant|controller): ", message), message
    assert "Fatal" not in message, message  # pythonfmu's message for an exception that escaped
    assert "internal error" not in message, message  # MKSlave's for one it caught: an unforeseen path
    return "failed"


def test_any_parameter_value_runs_or_is_rejected_and_nothing_crashes(fmus: dict[str, Path]) -> None:
    params = _parameters(fmus)
    outcomes: dict[str, int] = {}

    @settings(
        max_examples=EXAMPLES,
        deadline=None,  # FMU runs take tens of ms, more on a loaded machine: no timing flakiness
        derandomize=True,  # the same examples on every run: CI is reproducible
        database=None,
        suppress_health_check=[HealthCheck.too_slow],
    )
    @given(data=st.data())
    def one_example(data: st.DataObject) -> None:
        mode = data.draw(st.sampled_from(MODES), label="mode")
        chosen = data.draw(st.lists(st.sampled_from(params), min_size=1, max_size=3, unique=True), label="params")
        parameters: dict[str, dict[str, float | int]] = {i: dict(v) for i, v in mode.items()}
        for p in chosen:
            value = data.draw(_values(p), label=f"{p.instance}.{p.name}")
            # h_max on or just above its bound is valid and runs up to 1e7 RK4 steps (about a minute):
            # the bound's both sides are tested without stepping (test_h_max_bound_*).
            if p.name == "h_max" and isinstance(value, float):
                assume(not STOP / 1e7 <= value < STOP / 2e4)
            parameters.setdefault(p.instance, {})[p.name] = value
        exchange = data.draw(st.sampled_from(EXCHANGES), label="exchange")
        outcome = _check_outcome({"dt": DT, "stop_time": STOP, "parameters": parameters, "exchange": exchange}, fmus)
        outcomes[outcome] = outcomes.get(outcome, 0) + 1
        gc.collect()  # a double free shows at a collection: make it show here, at its example

    one_example()
    # every outcome occurred: the draws reach the rejections, the runs and the failed runs
    assert set(outcomes) == {"ok", "failed", "rejected"}, outcomes
    print(f"outcomes of {EXAMPLES} examples: {outcomes}")  # shown with pytest -s

    # After all that, in the same process: a normal run still gives the reference result.
    result = run(RunConfig(dt=DT, stop_time=4.0), fmus)
    assert result.ok
    ref = monolithic(dt=DT, n_steps=400)
    for name in ("x", "y", "theta", "u1", "u2"):
        # the same equations in one plain loop (tests/reference.py): the same float operations in the
        # same order, so equal to round-off; 1e-12 as in test_master.test_cosimulation_equals_monolithic_loop
        np.testing.assert_allclose(result.simulation.column(f"plant.{name}"), ref[name], rtol=0, atol=1e-12)


@pytest.mark.parametrize(
    ("settings_", "code"),
    [
        (["plant.d=1e200"], 2),
        (["plant.R=1e-300"], 2),
        (["plant.rc=1e300"], 2),
        (["controller.R=1e300"], 2),
        (["controller.d=5e-324"], 2),
        (["plant.h_max=5e-324"], 2),
        (["controller.dac_bits=32", "controller.u_max=5e-324"], 2),
        (["controller.e=5e-324", "controller.d=1e10"], 2),
        (["controller.K0_1=1.7976931348623157e308"], 1),
    ],
)
def test_cli_hostile_values_exit_with_one_line(tmp_path: Path, settings_: list[str], code: int) -> None:
    args = [a for s in settings_ for a in ("--set", s)]
    out = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, "-m", "cosim.cli", "run", "--stop-time", "0.1", "--no-plot", "--out", str(out), *args],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == code, (proc.returncode, proc.stderr)  # a signal is negative (or 128 + n)
    assert "Traceback" not in proc.stderr
    assert "Fatal" not in proc.stderr + proc.stdout
    if code == 2:
        (line,) = proc.stderr.splitlines()  # one line naming the value and what is allowed
        assert line.startswith("cosim run: error: ")
        assert settings_[-1].partition("=")[0] in line or settings_[0].partition("=")[0] in line
        assert not out.exists()
    else:
        assert proc.stderr == ""
        failed = [line for line in proc.stdout.splitlines() if "failed at t = " in line]
        assert len(failed) == 1  # the run's failure message is one line
        assert (out / "metrics.json").is_file()
