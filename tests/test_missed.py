"""Missed samples: a host that steps the controller past its sampling instants (issue 9, item 5).

The controller samples only at the start of a step.  A host that steps it at a step other
than ``Ts`` (FMPy's default output interval, a libcosim step of 20 ms with Ts = 10 ms) makes
it miss the instants inside its steps: output ``n_missed`` counts them, and the FMU warns once
(log category ``sampling``).  The definition is ``fmu_src/mk_onboard.py``'s docstring; the
expected counts here are worked out from it by hand, with integers.

Tier (a): the plain-Python onboard computer (``mk_onboard.Onboard``); tier (c): the built
controller in two independent hosts (FMPy's ``simulate_fmu``, OSP libcosim) and our own
master, which steps to ``t_next`` and so never misses one (metric ``missed_samples``).
"""

from __future__ import annotations

import gc
import math
import random
from pathlib import Path
from typing import Any

import pytest
from other_hosts import release_pythonfmu_state

from cosim.config import RunConfig
from cosim.experiment import run
from cosim.mk_system import MK
from fmu_src.mk_onboard import MAX_PASSED_INSTANTS, Measured, Onboard
from fmu_src.mk_variables import CONTROLLER, parameter_defaults

TS = 0.01
TOL = 1e-9 * TS  # the clock's: times closer than this are one instant (mk_onboard's docstring)


def _onboard(**changes: float | int) -> Onboard:
    return Onboard(parameter_defaults(CONTROLLER, Ts=TS, **changes))


def _host(onboard: Onboard, ends: list[float], start: float = 0.0) -> list[str]:
    """Step ``onboard`` from ``start`` through ``ends`` (each step starts where the one before ended).

    Returns the warnings of the steps, in order; every step must succeed.
    """
    warnings, t = [], start
    for end in ends:
        assert onboard.step(t, end - t, Measured()) is None
        if onboard.warning is not None:
            warnings.append(onboard.warning)
        t = end
    return warnings


# -- tier (a): the plain-Python onboard computer ---------------------------------------------------------------


@pytest.mark.parametrize("m", [2, 3, 4])
def test_a_host_at_m_times_ts_misses_the_m_minus_1_instants_inside_each_step(m: int) -> None:
    n = 150
    onboard = _onboard()
    (warning,) = _host(onboard, [(i + 1) * m * TS for i in range(n)])  # t = i·h, as FMPy computes it
    # each step [i·m·Ts, (i+1)·m·Ts] samples at its start and passes the m - 1 instants inside it
    assert (onboard.n_missed, onboard.n_samples) == (n * (m - 1), n)
    assert f"stepped past {m - 1} sampling instant" in warning
    assert "(the first at t = 0.01 s) in the step from t = 0.0 s" in warning
    assert warning.endswith(
        f"set its parameter Ts to the host's step ({m * TS!r} s), or step the controller at Ts (or to t_next)"
    )
    # t_next does not fall behind: after the late sample at the end, the next instant is (n·m + 1)·Ts
    assert onboard.t_next == (n * m + 1) * TS


@pytest.mark.parametrize(("a", "b", "missed"), [(3, 2, 200), (3, 10, 40)])
def test_a_host_step_that_is_no_multiple_of_ts_misses_the_instants_off_its_grid(a: int, b: int, missed: int) -> None:
    """Steps of h = (a/b)·Ts: instant k·Ts lies on the host's grid when b·k is a multiple of a, else inside a step."""
    n = 200
    onboard = _onboard()
    _host(onboard, [(i + 1) * a * TS / b for i in range(n)])
    inside = [k for k in range(1, n * a // b) if (b * k) % a != 0]  # 0 < k·Ts < n·h, off the grid
    assert onboard.n_missed == len(inside) == missed
    if a > b:  # h > Ts: every step starts with a sample due, late or on time
        assert onboard.n_samples == n
    else:  # h < Ts: a sample at each instant, on time or at the start of the step after it
        assert onboard.n_samples == n * a // b


def test_a_host_at_ts_misses_nothing_even_with_round_off_and_a_delay() -> None:
    onboard = _onboard(delay=0.5 * TS)  # the releases at t_k + Ts/2 fall inside the steps: they are no samples
    ends, t = [], 0.0
    for _ in range(3200):
        t += TS  # the round-off of an added step: 32.00000000000138 at the end, within the clock's tol
        ends.append(t)
    assert _host(onboard, ends) == []
    assert (onboard.n_missed, onboard.n_samples) == (0, 3200)


def test_a_host_stepping_to_t_next_misses_nothing_with_jitter_and_delay() -> None:
    onboard = _onboard(jitter=0.006, delay=0.0037, seed=3, jitter_distribution=1)
    t, sampled_at = 0.0, []
    while t < 8.0:
        end, samples = onboard.t_next, onboard.n_samples
        assert onboard.step(t, end - t, Measured()) is None
        assert onboard.warning is None
        if onboard.n_samples > samples:
            sampled_at.append(t)
        t = end
    assert onboard.n_missed == 0
    assert sampled_at == [onboard.clock.sample_time(k) for k in range(800)]  # each instant, on it


def test_jittered_instants_inside_steps_of_ts_are_all_missed() -> None:
    n, jitter, seed = 300, 0.004, 5
    onboard = _onboard(jitter=jitter, seed=seed)
    (warning,) = _host(onboard, [(i + 1) * TS for i in range(n)])
    # t_k = k·Ts + j_k (j_k the seeded draws, test_sampling.py): inside step k unless j_k is within round-off of 0
    rng = random.Random(seed)
    draws = [rng.random() * jitter for _ in range(n)]
    assert onboard.n_missed == sum(TOL < j < TS - TOL for j in draws) == n
    assert onboard.n_samples == n - 1  # each late, at the start of the next step (none due at t = 0)
    assert "step the controller to its output t_next (with jitter = 0.004 s, steps of Ts miss)" in warning


@pytest.mark.parametrize(
    ("end", "missed"),
    [
        (TS + 0.5 * TOL, 0),  # within round-off of the instant: the next step's, on time
        (TS - 0.5 * TOL, 0),
        (TS + 2 * TOL, 1),  # beyond it: stepped past, the sample at the next start is late
    ],
)
def test_an_instant_within_round_off_of_a_step_end_is_on_time(end: float, missed: int) -> None:
    onboard = _onboard()
    _host(onboard, [end, 2 * TS])
    assert onboard.n_missed == missed
    assert onboard.n_samples == 2


def test_instants_before_the_first_step_are_not_counted_but_a_gap_is() -> None:
    late_start = _onboard()
    assert _host(late_start, [0.5 + TS, 0.5 + 2 * TS], start=0.5) == []  # the run starts at 0.5 s
    assert (late_start.n_missed, late_start.n_samples) == (0, 2)
    gap = _onboard()
    assert gap.step(0.0, TS, Measured()) is None
    (warning,) = _host(gap, [0.06], start=0.05)  # not where the step before ended: 0.01..0.04 were passed
    assert gap.n_missed == 4
    assert "stepped past 4 sampling instants (the first at t = 0.01 s) in the step from t = 0.05 s" in warning


def test_the_warning_is_given_once_and_the_count_goes_on() -> None:
    onboard = _onboard()
    warnings = _host(onboard, [0.02, 0.03, 0.05, 0.08])  # passes 0.01, then 0.04, then 0.06 and 0.07
    assert len(warnings) == 1
    assert onboard.n_missed == 4


def test_a_huge_periodic_step_is_counted_in_constant_time() -> None:
    onboard = _onboard()
    assert onboard.step(0.0, 1e6, Measured()) is None  # 10^8 instants: counted, not enumerated
    assert onboard.n_missed == 10**8 - 1  # 0.01 .. 999999.99 s inside; 1e6 s is the next step's
    assert math.isclose(onboard.t_next, 1e6 + TS, rel_tol=0, abs_tol=1e-6)


def test_a_step_beyond_2_to_the_52_periods_fails_and_the_instance_goes_on() -> None:
    onboard = _onboard()
    failure = onboard.step(1e300, TS, Measured())  # k·Ts no longer tells neighbouring instants apart
    assert failure is not None
    assert "reaches 1e+302 sampling periods of Ts = 0.01 s; beyond 4.504e+15" in failure
    assert (onboard.n_missed, onboard.n_samples) == (0, 0)
    assert onboard.step(0.0, TS, Measured()) is None


def test_a_step_past_more_jittered_instants_than_can_be_drawn_fails_and_changes_nothing() -> None:
    onboard = _onboard(jitter=0.004)
    h = 1.5 * MAX_PASSED_INSTANTS * TS
    failure = onboard.step(0.0, h, Measured())
    assert failure is not None
    assert failure.startswith(f"the step from t = 0.0 s to {h!r} s passes about 1.5e+07 jittered sampling instants")
    assert (onboard.n_missed, onboard.n_samples, onboard.clock.k) == (0, 0, 0)
    assert onboard.step(0.0, TS, Measured()) is None  # the instance goes on


# -- tier (c): the built controller in other hosts ----------------------------------------------------------


def _fmpy(path: Path, tmp_path: Path, **options: Any) -> tuple[Any, list[tuple[int, str, str]]]:
    """FMPy's ``simulate_fmu`` of one FMU, with its log: ``(result, [(status, category, message)])``.

    FMPy frees the instance and unloads its library at the end: this instance is made here
    (``fmu_instance``), so that PythonFMU's state is released before that (tests/other_hosts.py).
    """
    from fmpy import extract, instantiate_fmu, read_model_description, simulate_fmu

    unzipped = extract(str(path), str(tmp_path / f"fmpy-{len(list(tmp_path.iterdir()))}"))
    description = read_model_description(unzipped)
    log: list[tuple[int, str, str]] = []

    def logger(component: object, instance: bytes, status: int, category: bytes, message: bytes) -> None:
        log.append((status, category.decode(), message.decode()))

    fmu = instantiate_fmu(unzipped, description, "CoSimulation", debug_logging=True, logger=logger)
    try:
        result = simulate_fmu(unzipped, model_description=description, fmu_instance=fmu, **options)
    finally:
        release_pythonfmu_state()
        fmu.freeInstance()
    return result, log


@pytest.mark.parametrize(("h", "n", "expected"), [(0.02, 150, 150), (0.01, 300, 0), (0.04, 80, 240)])
def test_fmpy_simulate_fmu_of_the_controller_counts_and_warns(
    fmus: dict[str, Path], tmp_path: Path, h: float, n: int, expected: int
) -> None:
    result, log = _fmpy(
        fmus["controller"],
        tmp_path,
        start_values={"Ts": TS},
        stop_time=n * h,
        output_interval=h,
        output=["n_missed", "n_samples", "t_next"],
    )
    assert len(result) == n + 1  # FMPy took n steps of h
    m = round(h / TS)  # expected, worked out by hand: each step passes the m - 1 instants inside it, n (m - 1)
    assert int(result["n_missed"][-1]) == expected
    assert int(result["n_samples"][-1]) == n
    if expected == 0:
        assert log == []  # nothing to say: the controller logs nothing when stepped at Ts
    else:
        ((status, category, message),) = log  # once, at the first step
        assert (status, category) == (1, "sampling")  # 1: fmi2Warning
        assert message.startswith(f"the host stepped past {m - 1} sampling instant")
        assert message.endswith(
            f"set its parameter Ts to the host's step ({h!r} s), or step the controller at Ts (or to t_next)"
        )
        assert int(result["n_missed"][1]) == m - 1  # counted from the first step on


def test_fmpy_default_output_interval_of_the_32_s_run_misses_three_in_four(
    fmus: dict[str, Path], tmp_path: Path
) -> None:
    """FMPy's default for the default experiment (32 s, step 0.01): it doubles the interval to 0.04 s."""
    result, log = _fmpy(fmus["controller"], tmp_path, output=["n_missed", "n_samples"])
    assert len(result) == 801  # 800 steps of 0.04 s (FMPy keeps at most 1000 intervals)
    assert (int(result["n_missed"][-1]), int(result["n_samples"][-1])) == (3 * 800, 800)
    assert [(s, c) for s, c, _ in log] == [(1, "sampling")]


@pytest.mark.libcosimpy
@pytest.mark.parametrize(("step_ms", "expected"), [(20, 100), (10, 0)])
def test_libcosim_at_20_ms_with_ts_10_ms_counts_the_missed_samples(
    fmus: dict[str, Path], step_ms: int, expected: int
) -> None:
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    log_output_level(CosimLogLevel.ERROR)
    execution = CosimExecution.from_step_size(step_size=step_ms * 1_000_000)  # libcosim's nanoseconds
    index = {
        n: execution.add_local_slave(CosimLocalSlave(fmu_path=str(fmus[n]), instance_name=n))
        for n in ("plant", "controller")
    }
    refs = {n: {v.name.decode(): v.reference for v in execution.slave_variables(i)} for n, i in index.items()}
    assert execution.real_initial_value(index["controller"], refs["controller"]["Ts"], TS)
    for c in MK.connections:
        (src, src_var), (dst, dst_var) = c.source.split("."), c.target.split(".")
        assert execution.connect_real_variables(index[src], refs[src][src_var], index[dst], refs[dst][dst_var]) == 0
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    n = 2000 // step_ms  # 2 s
    assert execution.step(n)
    wanted = [refs["controller"][v] for v in ("n_missed", "n_samples")]
    missed, samples = observer.last_integer_values(index["controller"], wanted)
    # expected, worked out by hand: a step of 2·Ts passes the one instant inside it
    assert (missed, samples) == (expected, n)
    assert release_pythonfmu_state() >= 2  # before libcosim unloads the binaries (tests/other_hosts.py)
    del execution, observer
    gc.collect()


# -- our master: it steps to t_next, so it never misses -------------------------------------------------------


@pytest.mark.parametrize(
    "config",
    [
        RunConfig(dt=0.01, stop_time=4.0),
        RunConfig(dt=0.01, stop_time=4.0, exchange="jacobi"),
        RunConfig(dt=0.001, stop_time=4.0, steps={"controller": 0.01}),  # multi-rate: plant 1 ms, Ts 10 ms
        RunConfig(dt=0.01, stop_time=4.0, steps={"controller": 0.02}),  # Ts 20 ms on a 10 ms grid
        RunConfig(dt=0.01, stop_time=4.0, parameters={"controller": {"delay": 0.0037}}),
        RunConfig(dt=0.001, stop_time=4.0, steps={"controller": 0.01}, parameters={"controller": {"delay": 0.01}}),
        RunConfig(dt=0.01, stop_time=4.0, parameters={"controller": {"jitter": 0.006, "seed": 3}}),
        RunConfig(
            dt=0.001,
            stop_time=4.0,
            steps={"controller": 0.01},
            parameters={"controller": {"jitter": 0.006, "delay": 0.0037, "seed": 3, "jitter_distribution": 1}},
        ),
        RunConfig(
            dt=0.005,
            stop_time=4.0,
            steps={"controller": 0.02, "plant": 0.01},
            parameters={"controller": {"jitter": 0.019, "feedback": 1, "encoder_counts": 1024}},
        ),
    ],
    ids=["default", "jacobi", "multi-rate", "ts-20ms", "delay", "delay-ts", "jitter", "jitter-delay", "odometry"],
)
def test_our_master_never_misses_a_sample(fmus: dict[str, Path], config: RunConfig) -> None:
    result = run(config, fmus)
    assert result.ok, result.metrics["message"]
    assert result.metrics["missed_samples"] == 0
    ts = config.steps.get("controller", config.dt)
    # one sample per period: jittered instants stay in order, and the last lies before the stop time
    assert result.metrics["controller_samples"] == round(4.0 / ts)
