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
import zipfile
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
from cosim.fmu import FmuError, FmuInstance
from fmu_src import mk_arith
from fmu_src import mk_model as mk
from fmu_src.fmi_support import CALLBACKS, MKSlave
from fmu_src.mk_controller import MKRobotController
from fmu_src.mk_plant import MAX_INTERNAL_STEPS, MKRobotPlant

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
            st.integers(),  # a Python int for a Real
            st.sampled_from(EDGE_INTS),  # 10**400 does not fit a float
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
            # h_max on or just above its bound is valid and runs up to 1e7 RK4 steps (measured 8-13 us
            # each: up to two minutes): both sides of the bound are tested without stepping, below.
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


@pytest.mark.pythonfmu_binary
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


# -- tier (a): the model's checks -------------------------------------------------------------------------

_BOUND = re.compile(r"(\|?)(\w+)\|? must be (at most|at least) (\S+)$")


@pytest.mark.parametrize(
    ("robot", "gains"),
    [
        ({"R": 1e200}, {}),
        ({"R": 1e8}, {}),  # det M = a^2 - b^2 cancels: ill conditioned
        ({"R": 1e-300}, {}),
        ({"d": 1e-300}, {}),
        ({"d": 1e200}, {}),
        ({"mc": 1e200}, {}),
        ({"rc": 1e300}, {}),
        ({"l": 1e300}, {}),
        ({}, {"e": 1e-300}),
        ({}, {"e": -1e300}),
        ({"d": 1e10}, {"e": 5e-324}),
    ],
)
def test_rejection_states_the_exact_bound(robot: dict[str, float], gains: dict[str, float]) -> None:
    """The range in the message is true: the bound it gives passes, the next float beyond fails."""
    p, c = mk.PAPER_ROBOT._replace(**robot), mk.PAPER_CONTROLLER._replace(**gains)
    with pytest.raises(ValueError, match=r"is not allowed") as info:
        mk.check_model(p, c)
    message = str(info.value)
    assert "\n" not in message
    found = _BOUND.search(message)
    assert found is not None, message
    name, bound = found[2], float(found[4])
    assert message.startswith(f"{name} = ")
    value = {**robot, **gains}[name]
    bound = math.copysign(bound, value)

    def rejected(v: float) -> bool:
        pv = p._replace(**{name: v}) if name in p._fields else p
        cv = c._replace(**{name: v}) if name in c._fields else c
        try:
            mk.check_model(pv, cv)
        except ValueError:
            return True
        return False

    assert not rejected(bound)
    assert rejected(math.nextafter(bound, value))


@pytest.mark.parametrize("robot", [mk.PAPER_ROBOT, mk.PAPER_ROBOT._replace(R=2.0, d=0.1, alpha=0.4)])
def test_condition_number_of_m_is_numpys(robot: mk.Robot) -> None:
    a, b = mk.mass_matrix(robot)
    # cond is computed from a + b and a - b directly, numpy's from an SVD: both within ~kappa*eps
    assert mk._m_condition(robot) == pytest.approx(np.linalg.cond(np.array([[a, b], [b, a]])), rel=1e-12)


@pytest.mark.parametrize(("k", "delta"), [(0.1 / 0.225, 0.0), (0.444, 1.0), (3.0, 0.3), (1.0, 0.0), (1e-3, 1.5)])
@pytest.mark.parametrize("theta", [0.0, 0.7, -2.0])
def test_condition_number_of_h_is_numpys_and_independent_of_theta(k: float, delta: float, theta: float) -> None:
    h = np.array(mk.decoupling_matrix(theta, k, delta, 1.0))
    # numpy's SVD of H: backward stable, relative error about kappa*eps (kappa <= 1.5e4 here)
    assert mk._h_condition(k, delta) == pytest.approx(np.linalg.cond(h), rel=1e-10)


def test_fixed_point_constant_beyond_the_float_range_saturates() -> None:
    """v·2^frac overflowed to inf and round(inf) raised; now the constant saturates and counts."""
    fixed = mk_arith.Fixed(64, 61)
    assert fixed.const(1e300) == fixed.hi
    assert fixed.const(-sys.float_info.max) == fixed.lo
    assert fixed.overflows == 2


# -- tier (b): the slave classes ---------------------------------------------------------------------------


def test_the_guarded_callbacks_are_every_method_pythonfmu_calls(fmus: dict[str, Path]) -> None:
    """Every Fmi2Slave method named in the FMU's binary (PySlaveInstance.cpp) is one MKSlave guards."""
    from pythonfmu import Fmi2Slave

    with zipfile.ZipFile(fmus["plant"]) as zf:
        binary = zf.read("binaries/linux64/MKRobotPlant.so")
    names = {m.decode() for m in re.findall(rb"[A-Za-z_][A-Za-z0-9_]{3,}", binary)}
    called = {n for n in names if callable(getattr(Fmi2Slave, n, None))}
    assert "do_step" in called
    assert "get_real" in called
    assert called <= set(CALLBACKS), called - set(CALLBACKS)
    for name in CALLBACKS:
        assert name in vars(MKSlave), name
        for cls in (MKRobotPlant, MKRobotController):
            assert name == "__init__" or name not in vars(cls), (cls, name)


def test_a_subclass_cannot_override_a_callback() -> None:
    with pytest.raises(TypeError, match="implement the hooks"):

        class Unguarded(MKRobotPlant):
            def do_step(self, current_time: float, step_size: float) -> bool:
                return True


def _vr(slave: MKSlave, name: str) -> int:
    return next(vr for vr, v in slave.vars.items() if v.name == name)


def _integer_vr(slave: MKSlave) -> int:
    """An Integer variable's reference (the plant has none: then one that does not exist)."""
    return next((vr for vr, v in slave.vars.items() if type(v).__name__ == "Integer"), 10**6)


def _errors(slave: MKSlave) -> list[str]:
    return [m.msg for m in slave.log_queue if m.status.name == "error"]


_BAD_CALLS: dict[str, Any] = {
    "get_real, unknown vr": lambda s: s.get_real([10**6]),
    "get_real, an Integer": lambda s: s.get_real([_vr(s, "R"), _integer_vr(s)]),
    "set_real, an Integer": lambda s: s.set_real([10**6], [1.0]),
    "set_real, lengths differ": lambda s: s.set_real([_vr(s, "R")], [1.0, 2.0]),
    "get_integer, a Real": lambda s: s.get_integer([_vr(s, "R")]),
    "set_integer, a Real": lambda s: s.set_integer([_vr(s, "R")], [1]),
    "get_boolean": lambda s: s.get_boolean([0]),
    "set_boolean": lambda s: s.set_boolean([0], [True]),
    "get_string": lambda s: s.get_string([0]),
    "set_string": lambda s: s.set_string([0], ["x"]),
    "setup_experiment, not a number": lambda s: s.setup_experiment("x", None, None),
    "_set_fmu_state": lambda s: s._set_fmu_state({}),
}


@pytest.mark.parametrize("cls", [MKRobotPlant, MKRobotController])
@pytest.mark.parametrize("call", list(_BAD_CALLS))
def test_a_callback_that_fails_logs_and_the_instance_refuses_to_step(cls: type[MKSlave], call: str) -> None:
    slave = cls(instance_name="x")
    _BAD_CALLS[call](slave)  # no exception: pythonfmu would make it fatal
    (error,) = _errors(slave)
    assert "\n" not in error
    assert slave.rejection is not None
    assert slave.do_step(0.0, 0.01) is False
    assert slave.rejection in slave.log_queue[-1].msg


def test_fallback_values_have_the_length_pythonfmu_reads() -> None:
    """PythonFMU's C++ reads one value per reference from the list a getter returns."""
    slave = MKRobotController(instance_name="c")
    assert all(math.isnan(v) for v in slave.get_real([10**6, 10**6 + 1]))
    assert slave.get_integer([_vr(slave, "R")] * 3) == [0, 0, 0]
    assert slave.get_boolean([0, 1]) == [False, False]
    assert slave.get_string([0]) == [""]
    assert MKSlave._fmu_state_to_bytes(object()) == b"{}"  # not JSON
    assert MKSlave._fmu_state_from_bytes(b"\xff") == {}  # not UTF-8
    assert slave._get_fmu_state() == {}  # not supported: an error logged, no state


class _BrokenStep(MKRobotPlant):
    def _step(self, current_time: float, step_size: float) -> bool:
        raise RuntimeError("an unforeseen bug")


class _BrokenInit(MKRobotPlant):
    def _declare(self) -> None:
        super()._declare()
        raise KeyError("an unforeseen bug")


def test_an_unexpected_exception_in_a_hook_is_logged_not_raised() -> None:
    plant = _BrokenStep(instance_name="p")
    plant.exit_initialization_mode()
    assert plant.do_step(0.0, 0.01) is False
    assert _errors(plant) == ["internal error in do_step: RuntimeError: an unforeseen bug"]
    assert plant.do_step(0.01, 0.01) is False  # refused from then on
    assert "cannot step at t = 0.01 s: internal error in do_step" in plant.log_queue[-1].msg


def test_an_instance_whose_init_failed_refuses_and_is_never_built() -> None:
    plant = _BrokenInit(instance_name="p")  # no exception
    assert plant.rejection == "internal error in __init__: KeyError: 'an unforeseen bug'"
    plant.exit_initialization_mode()
    assert plant.do_step(0.0, 0.01) is False
    with pytest.raises(RuntimeError, match="an unforeseen bug"):
        plant.to_xml()  # only the builder calls it: a broken class must not become an FMU


def _controller_rejection(**params: float) -> str | None:
    controller = MKRobotController(instance_name="c")
    for name, value in params.items():
        setattr(controller, name, value)
    controller.exit_initialization_mode()
    return controller.rejection


@pytest.mark.parametrize("bits", [3, 12, 32])  # with 2 bits (LSB = u_max) every u_max > 0 works
def test_dac_lsb_bound_is_exact(bits: int) -> None:
    """u_max/(2^(bits-1) - 1) divides every sample's torque: an LSB that underflows to 0 is rejected."""
    message = _controller_rejection(dac_bits=bits, u_max=5e-324)
    assert message is not None
    found = re.search(r"u_max must be at least (\S+)$", message)
    assert found is not None, message
    least = float(found[1])
    assert _controller_rejection(dac_bits=bits, u_max=least) is None
    assert _controller_rejection(dac_bits=bits, u_max=math.nextafter(least, 0.0)) is not None


def test_execution_time_bound_is_exact() -> None:
    message = _controller_rejection(clock_hz=5e-324)
    assert message is not None
    assert message.startswith("clock_hz = 5e-324 is not allowed: the execution-time estimate")
    found = re.search(r"clock_hz must be at least (\S+)$", message)
    assert found is not None, message
    least = float(found[1])
    assert _controller_rejection(clock_hz=least) is None
    assert _controller_rejection(clock_hz=math.nextafter(least, 0.0)) is not None


def test_float32_law_rejects_constants_beyond_single_precision() -> None:
    message = _controller_rejection(arithmetic=1, K0_1=1e39)
    assert message == (
        "K0_1 = 1e+39 is not allowed: the control law's constant K0_1 = 1e+39 must not exceed "
        "3.4028234663852886e+38 in magnitude; with the other parameters as given, K0_1 must be at most "
        "3.4028234663852886e+38"
    )
    assert _controller_rejection(arithmetic=0, K0_1=1e39) is None  # float64 holds it


def test_word_too_short_for_the_default_fraction_names_the_word() -> None:
    assert _controller_rejection(word_length=3) == (
        "word_length = 3 is not allowed with fraction_length = 16: it must be at least fraction_length + 3 = 19 "
        "(a sign bit and two integer bits, so that pi fits)"
    )


def _plant(start: float | None, stop: float | None, h_max: float) -> MKRobotPlant:
    plant = MKRobotPlant(instance_name="p")
    if start is not None:
        plant.setup_experiment(start, stop, None)
    plant.h_max = h_max
    plant.exit_initialization_mode()
    return plant


def test_h_max_bound_below_is_rejected_at_and_above_accepted() -> None:
    least = 0.1 / MAX_INTERNAL_STEPS  # stop - start = 0.1 s: the bound of the message
    below = _plant(0.0, 0.1, math.nextafter(least, 0.0))
    assert below.rejection is not None
    assert below.rejection.startswith(f"h_max = {math.nextafter(least, 0.0)!r} is not allowed")
    found = re.search(r"h_max must be at least \(stop - start\)/10,000,000 = (\S+) s$", below.rejection)
    assert found is not None, below.rejection
    assert _plant(0.0, 0.1, float(found[1])).rejection is None  # the bound the message gives is allowed
    assert _plant(0.0, 0.1, least).rejection is None
    assert _plant(5.0, 5.1, least).rejection is None  # the span counts, not the stop time
    assert _plant(0.0, None, 5e-324).rejection is None  # no stop time: only the per-step guard


@pytest.mark.parametrize(("d", "R"), [(0.225, 1e-10), (1e6, 0.254), (0.5, 0.25)])  # d > R: else no finite theta0 fails
def test_theta0_bound_is_exact(d: float, R: float) -> None:
    """theta0*d/R are the initial wheel angles: the bound given passes, the next float fails."""
    rejection = _plant_with(theta0=sys.float_info.max, d=d, R=R)
    assert rejection is not None
    found = re.search(r"\|theta0\| must be at most (\S+)$", rejection)
    assert found is not None, rejection
    least = float(found[1])
    assert _plant_with(theta0=least, d=d, R=R) is None
    assert _plant_with(theta0=math.nextafter(least, math.inf), d=d, R=R) is not None


def _plant_with(**params: float) -> str | None:
    plant = MKRobotPlant(instance_name="p")
    for name, value in params.items():
        setattr(plant, name, value)
    plant.exit_initialization_mode()
    return plant.rejection


def test_h_max_per_step_guard_fails_the_step_fast() -> None:
    plant = _plant(0.0, None, 1e-12)  # no stop time given: no bound at initialisation
    assert plant.do_step(0.0, 0.01) is False  # 1e10 internal steps would take a day
    assert "needs 1e+10 internal steps of h_max = 1e-12 s; at most 10,000,000 are allowed" in _errors(plant)[-1]
    plant = _plant(0.0, None, 5e-324)
    assert plant.do_step(0.0, 0.01) is False  # 0.01/5e-324 = inf: math.ceil(inf) raised before
    assert "needs inf internal steps" in _errors(plant)[-1]


@pytest.mark.parametrize(
    ("value", "words"),
    [
        (10**400, "plant.mc = (an integer of about 401 digits) is not allowed: it must be a number in the float range"),
        ("7", "plant.mc = '7' is not allowed: it must be a number in the float range"),
    ],
)
def test_master_rejects_values_that_are_no_float(fmus: dict[str, Path], value: object, words: str) -> None:
    with pytest.raises(ConfigError) as info:
        run(RunConfig(stop_time=0.1, parameters={"plant": {"mc": value}}), fmus)  # type: ignore[dict-item]
    assert str(info.value) == words


@pytest.mark.parametrize(
    "value",
    [10**400, -(10**5000), 2**31, 8.5, math.nan, math.inf],
    ids=["1e400", "-1e5000", "2^31", "8.5", "nan", "inf"],
)
def test_master_rejects_integers_it_cannot_pass(fmus: dict[str, Path], value: float) -> None:
    with pytest.raises(ConfigError, match=r"^controller\.seed = .* is not allowed: it must (be|fit) a"):
        run(RunConfig(stop_time=0.1, parameters={"controller": {"seed": value}}), fmus)


# -- tier (c): the FMI functions the master never calls, on the real FMU -------------------------------------


def test_fmi_functions_outside_the_masters_use_never_crash(fmus: dict[str, Path]) -> None:
    """FMI calls that made PythonFMU fatal (an exception in Python) now log an error; fmi2Reset recovers."""
    for _ in range(2):  # twice: a double free would show at the second instantiation or at gc
        with FmuInstance(fmus["plant"], "plant") as inst:
            fmu = inst._fmu  # FMPy's FMU2Slave, for the calls FmuInstance does not offer
            assert fmu is not None
            assert fmu.getBoolean([0]) == [False]  # fmi2OK: pythonfmu's status for a Python method that returns
            assert fmu.getString([0]) == [b""]
            state = fmu.getFMUstate()
            fmu.setFMUstate(state)  # not supported: the instance refuses from now on
            fmu.freeFMUstate(state)
            assert [s for s, _ in inst.messages].count("ERROR") == 4
            assert "FATAL" not in [s for s, _ in inst.messages]
            inst.messages.clear()
            fmu.reset()  # a new Python object: the refusal is gone
            inst.initialize({}, 0.0, 0.1)  # raises FmuError if anything logs an error
            step = inst.stepper()
            for k in range(10):
                step(k * 0.01, 0.01)
            assert "FATAL" not in [s for s, _ in inst.messages]
        gc.collect()
    with FmuInstance(fmus["controller"], "controller") as inst:
        fmu = inst._fmu
        assert fmu is not None
        fmu.setBoolean([0], [True])
        with pytest.raises(FmuError, match="variable with valueReference=0 is not of type Boolean"):
            inst.initialize({}, 0.0, 0.1)  # the error logged before initialisation: a rejection
