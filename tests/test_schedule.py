"""Tier (a) for the master: its schedule, exchange and recorder without FMUs.

The fake instances implement the small part of :class:`cosim.fmu.FmuInstance`
that :func:`cosim.master.simulate` uses (``names``, ``real_port``, ``stepper``,
``get_integers``); their steps are scripted, so each test says exactly what an
instance publishes and checks what the master did with it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import pytest

from cosim import master
from cosim.fmu import FmuError
from cosim.master import Connection, Schedule, simulate


class FakePort:
    """``get``/``set`` of some Real variables of a :class:`FakeInstance`."""

    def __init__(self, values: dict[str, float], names: Sequence[str]) -> None:
        self._values, self._names = values, list(names)

    def get(self) -> list[float]:
        return [self._values[n] for n in self._names]

    def set(self, values: Sequence[float]) -> None:
        self._values.update(zip(self._names, values, strict=True))


class FakeInstance:
    """An instance whose step is ``on_step(values, t, h)``, which updates ``values`` (all Reals by name)."""

    def __init__(
        self,
        outputs: dict[str, float],
        inputs: dict[str, float],
        on_step: Callable[[dict[str, float], float, float], None] | None = None,
        integers: dict[str, int] | None = None,
    ) -> None:
        self.values = {**outputs, **inputs}
        self._causality = {**dict.fromkeys(outputs, "output"), **dict.fromkeys(inputs, "input")}
        self._on_step = on_step
        self.integers = dict(integers or {})
        self.calls: list[tuple[float, float, dict[str, float]]] = []  # (t, h, inputs when stepped)

    def names(self, causality: str, type_: str = "Real") -> list[str]:
        if type_ == "Integer":
            return list(self.integers) if causality == "output" else []
        return [n for n, c in self._causality.items() if c == causality]

    def real_port(self, names: Sequence[str]) -> FakePort:
        return FakePort(self.values, names)

    def get_integers(self, names: Sequence[str]) -> list[int]:
        return [self.integers[n] for n in names]

    def stepper(self) -> Callable[[float, float], None]:
        def do_step(t: float, h: float) -> None:
            self.calls.append((t, h, {n: self.values[n] for n in self.names("input")}))
            if self._on_step is not None:
                self._on_step(self.values, t, h)

        return do_step


def _run(instances: dict[str, Any], connections: Sequence[Connection] = (), **kwargs: Any) -> master.SimulationResult:
    kwargs.setdefault("order", list(instances))
    return simulate(instances, connections, **kwargs)


Publish = Callable[[str, float], float]


Point = tuple[float, bool, list[master.Step]]  # (t, at a grid row, the steps planned there)


def _drive(
    schedule: Schedule, publish: Publish, t_next: dict[str, float] | None = None, until: int | None = None
) -> tuple[list[Point], dict[str, float]]:
    """Run ``schedule`` as the master does; ``publish(name, end)`` is the t_next an instance gives after a step.

    Returns the communication points as ``(t, at_row, steps)`` and the t_next values
    last published; stops at the end, or before anything steps at row ``until``.
    """
    if t_next is None:  # after initialisation: as after a step that ended at the start
        t_next = {n: publish(n, schedule.t) for n in schedule.clocked}
    points: list[Point] = []
    while not schedule.finished and not (schedule.at_row and schedule.k == until):
        due = schedule.due()
        steps = schedule.plan(due, t_next)
        points.append((schedule.t, schedule.at_row, steps))
        for name, _, end in steps:
            if name in t_next:
                t_next[name] = publish(name, end)
        schedule.advance(steps)
    return points, t_next


def _on_grid(schedule: Schedule) -> Publish:
    """An ideal periodic clock: each event-driven instance asks for the grid point ``n_i`` base steps on."""
    return lambda name, end: schedule.row_time(round((end - schedule.t0) / schedule.dt) + schedule.step_counts[name])


# -- the schedule, fed t_next directly ---------------------------------------------------------------------


def test_grid_instances_step_every_n_i_base_steps() -> None:
    schedule = Schedule({"a": 1, "b": 3}, ["a", "b"], (), dt=0.1, n_steps=6)
    points, _ = _drive(schedule, _on_grid(schedule))
    rows = [schedule.row_time(k) for k in range(7)]  # t_k = t0 + k·dt from the counter
    assert [(t, at_row) for t, at_row, _ in points] == [(rows[k], True) for k in range(6)]
    for k, (_, _, steps) in enumerate(points):
        expected = [("a", 0.1, rows[k + 1])]  # whole own steps: h = n_i·dt exactly
        if k % 3 == 0:
            expected.append(("b", 3 * 0.1, rows[k + 3]))
        assert steps == expected, k
    assert schedule.finished
    assert schedule.t == rows[6]


def test_events_off_the_grid_cut_grid_steps_and_are_not_rows() -> None:
    """c asks for 0.05 (off the grid), then 0.3 (a grid point up to round-off), then 1.0 (after the stop)."""
    script = {0.0: 0.05, 0.05: 0.3, 0.3: 1.0, 0.4: 1.5}
    schedule = Schedule({"p": 2}, ["c", "p"], {"c"}, dt=0.1, n_steps=4)
    points, _ = _drive(schedule, lambda name, end: script[round(end, 12)])
    row = schedule.row_time
    assert [t for t, _, _ in points] == [0.0, 0.05, row(1), row(2), row(3)]  # 0.3 snapped to t_3 = 3·0.1
    assert [at_row for _, at_row, _ in points] == [True, False, True, True, True]
    # (instance, h, end) in decimal; the floats differ from them by the round-off of one subtraction of
    # times below 1 s, hence abs=1e-15
    assert [steps for _, _, steps in points] == [
        [("c", 0.05, 0.05), ("p", 0.05, 0.05)],  # p's own step [0, 0.2) cut at c's event
        [("c", pytest.approx(0.25, abs=1e-15), row(3)), ("p", pytest.approx(0.15, abs=1e-15), row(2))],
        [],  # row 1: nobody's step ends here; recorded all the same
        [("p", pytest.approx(0.1, abs=1e-15), row(3))],  # p's next own step [0.2, 0.4) cut at t_3
        [("c", pytest.approx(0.1, abs=1e-15), row(4)), ("p", pytest.approx(0.1, abs=1e-15), row(4))],  # 1.0: the stop
    ]
    assert schedule.finished


@pytest.mark.parametrize(
    ("t0", "t", "expected"),
    [
        (0.0, 0.03 + 0.4e-11, 3 * 0.01),  # within 1e-9·dt = 1e-11 s of t_3: t_3
        (0.0, 0.03 - 0.4e-11, 3 * 0.01),
        (0.0, 0.03 + 2e-11, 0.03 + 2e-11),  # farther: an instant of its own
        (1.0, 1.0 + 0.07 + 1e-13, 1.0 + 7 * 0.01),  # t_k = t0 + k·dt
        (0.0, math.inf, math.inf),  # no grid point: plan clips it at the stop time
    ],
)
def test_snap_to_the_grid_within_1e_9_dt(t0: float, t: float, expected: float) -> None:
    assert Schedule({"a": 1}, ["a"], (), dt=0.01, n_steps=10, t0=t0).snap(t) == expected


def test_snap_leaves_nan_for_plan_to_reject() -> None:
    assert math.isnan(Schedule({"a": 1}, ["a"], (), dt=0.01, n_steps=10).snap(math.nan))


def test_an_event_within_round_off_of_a_grid_point_steps_on_the_grid() -> None:
    """A periodic controller whose period is n·dt up to round-off: every point is a row."""
    schedule = Schedule({"p": 1}, ["c", "p"], {"c"}, dt=0.001, n_steps=40)
    ts = 10 * 0.001  # 0.01 here, not 10·dt to the bit at every sample
    points, _ = _drive(schedule, lambda name, end: (round(end / ts) + 1) * ts)
    assert all(at_row for _, at_row, _ in points)
    assert len(points) == 40
    assert [t for t, _, s in points if s[0][0] == "c"] == [schedule.row_time(k) for k in range(0, 40, 10)]


@pytest.mark.parametrize("bad", [0.1, 0.1 - 1e-13, -1.0, math.nan])
def test_plan_rejects_a_step_that_does_not_advance(bad: float) -> None:
    schedule = Schedule({"p": 1}, ["c", "p"], {"c"}, dt=0.1, n_steps=4)
    schedule.advance(schedule.plan(["c", "p"], {"c": 0.1}))
    with pytest.raises(FmuError, match=r"asks for its next step to end at t = .* s, not after t = 0\.1 s") as err:
        schedule.plan(schedule.due(), {"c": bad})
    assert err.value.instance == "c"


@pytest.mark.parametrize(
    ("counts", "clocked", "n_steps"),
    [
        ({"c": 1, "p": 1}, {"c"}, 12),  # the paper's circle
        ({"c": 10, "p": 1}, {"c"}, 40),  # a 10 ms controller on a 1 ms plant
        ({"c": 1, "p": 2}, {"c"}, 12),  # the plant's steps cut at every controller sample
        ({"c": 2, "p": 4}, {"c"}, 16),
        ({"c": 3, "p": 2}, {"c"}, 12),  # cuts inside steps, period 6
        ({"c": 2, "p": 2}, {"c"}, 12),  # odd rows with nobody due
        ({"c": 2, "p": 3, "q": 1}, {"c"}, 12),  # two grid instances
        ({"c": 2, "d": 3, "p": 1}, {"c", "d"}, 12),  # two clocks
        ({"a": 2, "b": 3}, set(), 12),  # no clock at all
    ],
)
@pytest.mark.parametrize("t0", [0.0, 0.37])
def test_grid_pattern_is_what_the_schedule_does_with_events_on_the_grid(
    counts: dict[str, int], clocked: set[str], n_steps: int, t0: float
) -> None:
    """The fast path's precomputed steps (integer arithmetic) against the event-driven schedule, to the bit."""
    schedule = Schedule(counts, list(counts), clocked, dt=0.01, n_steps=n_steps, t0=t0)
    pattern = schedule.grid_pattern()
    assert pattern is not None
    points, _ = _drive(schedule, _on_grid(schedule))
    row = schedule.row_time
    expanded = [
        (
            row(k),
            True,
            [
                (s.name, counts[s.name] * 0.01 if s.whole else row(k + s.m) - row(k), row(k + s.m))
                for s in pattern[k % len(pattern)]
            ],
        )
        for k in range(n_steps)
    ]
    assert points == expanded


@pytest.mark.parametrize(
    ("counts", "n_steps", "max_period"),
    [
        ({"c": 2, "p": 1}, 13, 4096),  # the stop time is not a multiple of the controller step
        ({"p": 1}, 10, 4096),  # an event-driven instance without a step count
        ({"c": 97, "p": 89}, 97 * 89, 4096),  # a period longer than max_period
    ],
)
def test_no_grid_pattern_where_the_schedule_does_not_repeat(
    counts: dict[str, int], n_steps: int, max_period: int
) -> None:
    schedule = Schedule(counts, ["c", "p"], {"c"}, dt=0.01, n_steps=n_steps)
    assert schedule.grid_pattern(max_period) is None


@pytest.mark.parametrize("k", [1, 2, 3, 5, 6, 10, 15])
def test_resume_at_a_row_is_where_the_schedule_gets_with_events_on_the_grid(k: int) -> None:
    """From row k on both see events off the grid: the same steps from there to the end."""
    counts = {"c": 2, "p": 4, "q": 3}
    stepped = Schedule(counts, list(counts), {"c"}, dt=0.01, n_steps=24)
    _, t_next = _drive(stepped, _on_grid(stepped), until=k)
    resumed = Schedule(counts, list(counts), {"c"}, dt=0.01, n_steps=24)
    resumed.resume(k)
    assert (resumed.t, resumed.k, resumed.due()) == (stepped.t, stepped.k, stepped.due())

    def off_grid(name: str, end: float) -> float:
        return end + 0.013  # an event every 1.3 base steps from now on

    after_stepping, _ = _drive(stepped, off_grid, dict(t_next))
    after_resuming, _ = _drive(resumed, off_grid, dict(t_next))
    assert after_resuming == after_stepping
    assert any(not at_row for _, at_row, _ in after_stepping)  # it did leave the grid


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (({"a": 0}, ["a"], ()), "step count of a = 0"),
        (({"a": 1.5}, ["a"], ()), "step count of a = 1.5"),
        (({}, ["a"], ()), "no step count for 'a'"),
        (({"a": 1}, ["a", "a"], ()), "names an instance twice"),
        (({"a": 1}, ["a"], {"c"}), "event-driven instance 'c' is not in order"),
    ],
)
def test_schedule_rejects(args: tuple[Any, ...], words: str) -> None:
    with pytest.raises(ValueError, match=words):
        Schedule(*args, dt=0.1, n_steps=4)


# -- the exchange and the recorder, with fake instances ------------------------------------------------------


def _loop(exchange: str, n_controller: int = 1) -> tuple[master.SimulationResult, FakeInstance, FakeInstance]:
    """x' = u, u = -x sampled: the plant integrates (explicit Euler), the controller holds -x."""

    def plant_step(v: dict[str, float], t: float, h: float) -> None:
        v["x"] += v["u"] * h

    def controller_step(v: dict[str, float], t: float, h: float) -> None:
        v["u"] = -v["x"]

    plant = FakeInstance({"x": 1.0}, {"u": 0.0}, plant_step)
    controller = FakeInstance({"u": 0.0}, {"x": 0.0}, controller_step)
    result = _run(
        {"plant": plant, "controller": controller},
        [Connection("plant.x", "controller.x"), Connection("controller.u", "plant.u")],
        dt=0.1,
        n_steps=6,
        step_counts={"plant": 1, "controller": n_controller},
        order=["controller", "plant"],
        exchange=exchange,
    )
    assert result.status == "ok"
    return result, plant, controller


def _reference(n_steps: int, h: float, delay: bool) -> tuple[list[float], list[float]]:
    """The same loop in plain Python: x and the applied u at each row (with ``delay``: u one sample late)."""
    x, held, applied, xs, us = 1.0, 0.0, 0.0, [], []
    for _ in range(n_steps):
        computed = -x
        applied = held if delay else computed
        held = computed
        xs.append(x)
        us.append(applied)
        x += applied * h
    return [*xs, x], [*us, applied]


def _pair() -> master.Exchange:
    """a doubles its input into y; b adds 1 to its input into z; a's input is z, b's is y."""
    a = FakeInstance({"y": 1.0}, {"u": 0.0}, lambda v, t, h: v.update(y=2 * v["u"]))
    b = FakeInstance({"z": 5.0}, {"y": 0.0}, lambda v, t, h: v.update(z=v["y"] + 1))
    return master.Exchange({"a": a, "b": b}, [Connection("b.z", "a.u"), Connection("a.y", "b.y")])


def test_exchange_gauss_seidel_alone() -> None:
    bus = _pair()
    bus.gauss_seidel(0.0, [("a", 0.1, 0.1), ("b", 0.1, 0.1)])
    assert bus.inputs == {"a": (5.0,), "b": (10.0,)}  # b read the y that a computed just before
    assert bus.outputs == {"a": [10.0], "b": [11.0]}  # visible at once
    assert bus.steps_done == [1, 1]


def test_exchange_jacobi_alone() -> None:
    bus = _pair()
    bus.jacobi(0.0, [("a", 0.1, 0.1), ("b", 0.1, 0.1)])
    assert bus.inputs == {"a": (5.0,), "b": (1.0,)}  # both read the outputs at t = 0
    assert bus.outputs == {"a": [1.0], "b": [5.0]}  # the steps have not ended for the master yet
    bus.reveal(["a"])  # a's step ends: its outputs become visible, b's not yet
    assert bus.outputs == {"a": [10.0], "b": [5.0]}
    bus.reveal(["b"])
    assert bus.outputs == {"a": [10.0], "b": [2.0]}


def test_gauss_seidel_reads_the_newest_outputs() -> None:
    result, plant, _ = _loop("gauss-seidel")
    xs, us = _reference(6, 0.1, delay=False)
    # identical float operations in the same order: equal to the bit
    np.testing.assert_array_equal(result.column("plant.x"), xs)
    np.testing.assert_array_equal(result.column("plant.u"), us)  # applied over [t_k, t_k+1): no delay
    np.testing.assert_array_equal(result.column("controller.x"), [*xs[:-1], xs[-2]])  # sampled at t_k; then held
    assert [call[2]["u"] for call in plant.calls] == us[:-1]


def test_jacobi_shows_a_step_s_outputs_when_it_ends() -> None:
    result, _, _ = _loop("jacobi")
    xs, us = _reference(6, 0.1, delay=True)
    np.testing.assert_array_equal(result.column("plant.x"), xs)
    np.testing.assert_array_equal(result.column("plant.u"), us)  # one sample of delay
    assert us[:2] == [0.0, -1.0]  # the start value, then the torque computed at t_0


@pytest.mark.parametrize(
    ("exchange", "seen"), [("gauss-seidel", [-1.0, -1.0, -0.8, -0.8]), ("jacobi", [0.0, 0.0, -1.0, -1.0])]
)
def test_a_two_step_controller_is_held_and_under_jacobi_seen_at_its_step_s_end(
    exchange: str, seen: list[float]
) -> None:
    """Controller steps [0, 0.2), [0.2, 0.4): its torque from x(0) = 1 is -1; x(0.2) = 0.8 gives -0.8."""
    result, plant, _ = _loop(exchange, n_controller=2)
    # x(0.2) = 1 - 2·0.1: two Euler steps below 1, so abs=1e-15 covers their round-off
    assert [call[2]["u"] for call in plant.calls][:4] == pytest.approx(seen, abs=1e-15)
    assert result.n_instance_steps == {"plant": 6, "controller": 3}


def test_rows_hold_outputs_seen_at_t_k_and_inputs_applied_from_t_k() -> None:
    """An event every half base step: c counts its steps, p counts its steps and records what it was given."""
    controller = FakeInstance({"n": 0.0, "t_next": 0.05}, {"x": 0.0}, _count_and_clock(0.05))
    plant = FakeInstance({"x": 0.0}, {"u": -1.0}, lambda v, t, h: v.update(x=v["x"] + 1))
    result = _run(
        {"plant": plant, "controller": controller},
        [Connection("controller.n", "plant.u"), Connection("plant.x", "controller.x")],
        dt=0.1,
        n_steps=3,
        step_counts={"plant": 1, "controller": 1},
        order=["controller", "plant"],
    )
    assert result.status == "ok"
    assert result.columns == ["time", "plant.x", "plant.u", "controller.n", "controller.t_next", "controller.x"]
    np.testing.assert_array_equal(result.column("time"), [0.0, 0.1, 0.2, 3 * 0.1])  # the 0.05 points: no rows
    np.testing.assert_array_equal(result.column("controller.n"), [0, 2, 4, 6])  # steps done by t_k
    np.testing.assert_array_equal(result.column("plant.x"), [0, 2, 4, 6])
    np.testing.assert_array_equal(result.column("plant.u"), [1, 3, 5, 6])  # over [t_k, ...): c stepped first
    np.testing.assert_array_equal(result.column("controller.x"), [0, 2, 4, 5])  # last row: the last applied
    assert result.n_instance_steps == {"plant": 6, "controller": 6}
    assert [t for t, _, _ in plant.calls] == pytest.approx([0.0, 0.05, 0.1, 0.15, 0.2, 0.25], abs=1e-15)


def _count_and_clock(period: float) -> Callable[[dict[str, float], float, float], None]:
    """A fake controller's step: count the steps in ``n``, ask for the next multiple of ``period``."""

    def step(v: dict[str, float], t: float, h: float) -> None:
        v["n"] += 1
        v["t_next"] = (round((t + h) / period) + 1) * period

    return step


@pytest.mark.parametrize("n_instances", [1, 2, 3])
def test_recorder_lays_rows_out_by_instance_and_keeps_only_those_written(n_instances: int) -> None:
    layout = [(f"i{j}", [f"o{j}", "p"], [f"u{j}"]) for j in range(n_instances)]
    recorder = master.Recorder(layout, n_rows=4)
    assert recorder.columns == [
        "time",
        *[c for j in range(n_instances) for c in (f"i{j}.o{j}", f"i{j}.p", f"i{j}.u{j}")],
    ]
    for k in range(2):
        outputs = [[10.0 * j + k, 0.5] for j in range(n_instances)]
        inputs = [(-1.0 * j - k,) for j in range(n_instances)]
        recorder.record(k, 0.1 * k, outputs, inputs)
    rows = recorder.rows()
    assert rows.shape == (2, 1 + 3 * n_instances)  # two of four rows written: the rest is not kept
    np.testing.assert_array_equal(
        rows[1], [0.1, *[v for j in range(n_instances) for v in (10.0 * j + 1, 0.5, -1.0 * j - 1)]]
    )


def test_unconnected_inputs_keep_their_start_values_and_a_later_connection_wins() -> None:
    source = FakeInstance({"a": 1.0, "b": 2.0}, {}, lambda v, t, h: v.update(a=v["a"] + 1, b=v["b"] + 1))
    other = FakeInstance({"c": 10.0}, {})
    sink = FakeInstance({}, {"p": 0.0, "q": 7.0, "r": 0.0})
    result = _run(
        {"source": source, "other": other, "sink": sink},
        [Connection("source.a", "sink.p"), Connection("source.a", "sink.r"), Connection("other.c", "sink.r")],
        dt=0.1,
        n_steps=2,
        step_counts={"source": 1, "other": 1, "sink": 1},
    )
    assert [call[2] for call in sink.calls] == [{"p": 2.0, "q": 7.0, "r": 10.0}, {"p": 3.0, "q": 7.0, "r": 10.0}]
    np.testing.assert_array_equal(result.column("sink.q"), [7.0, 7.0, 7.0])


def test_integer_outputs_are_read_at_the_end() -> None:
    inst = FakeInstance({"x": 0.0}, {}, integers={"n": 3})
    result = _run({"a": inst}, dt=0.1, n_steps=2, step_counts={"a": 1})
    assert result.integers == {"a.n": 3}


def test_order_must_name_every_instance_once() -> None:
    a, b = FakeInstance({"x": 0.0}, {}), FakeInstance({"x": 0.0}, {})
    with pytest.raises(ValueError, match=r"must name every instance once: a, b"):
        _run({"a": a, "b": b}, dt=0.1, n_steps=2, step_counts={"a": 1, "b": 1}, order=["a"])


# -- the fast path along the repeating schedule --------------------------------------------------------------


def _drifting_clock(rows: int) -> Callable[[dict[str, float], float, float], None]:
    """A controller whose samples are on the 2·dt grid for ``rows`` rows, then 0.3 of a base step late."""

    def step(v: dict[str, float], t: float, h: float) -> None:
        v["u"] = -v["x"]
        k = round((t + h) / 0.1)
        v["t_next"] = (k + 2) * 0.1 if k + 2 < rows else (k + 2.3) * 0.1

    return step


def _drift_run(
    exchange: str, rows: int, monkeypatch: pytest.MonkeyPatch, fast: bool
) -> tuple[master.SimulationResult, list[int]]:
    handed_over: list[int] = []
    run_on_grid = master._run_on_grid

    def spy(*args: Any) -> int:  # the real fast loop; only its hand-over row is noted
        handed_over.append(run_on_grid(*args))
        return handed_over[-1]

    monkeypatch.setattr(master, "_run_on_grid", spy)
    if not fast:
        monkeypatch.setattr(master, "_MAX_PATTERN", 0)  # no pattern: the general loop from row 0
    plant = FakeInstance({"x": 1.0}, {"u": 0.0}, lambda v, t, h: v.update(x=v["x"] + v["u"] * h))
    controller = FakeInstance({"u": 0.0, "t_next": 0.2}, {"x": 0.0}, _drifting_clock(rows))
    result = _run(
        {"plant": plant, "controller": controller},
        [Connection("plant.x", "controller.x"), Connection("controller.u", "plant.u")],
        dt=0.1,
        n_steps=40,
        step_counts={"plant": 1, "controller": 2},
        order=["controller", "plant"],
        exchange=exchange,
    )
    monkeypatch.undo()
    return result, handed_over


@pytest.mark.parametrize("exchange", ["gauss-seidel", "jacobi"])
@pytest.mark.parametrize(("rows", "hand_over"), [(100, 40), (17, 16), (0, 2)])
def test_fast_path_equals_the_general_loop(
    exchange: str, rows: int, hand_over: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    """On the grid all the way, leaving it at row 16, or after its first step: the same run to the bit."""
    fast, handed_over = _drift_run(exchange, rows, monkeypatch, fast=True)
    general, not_used = _drift_run(exchange, rows, monkeypatch, fast=False)
    assert handed_over == [hand_over]
    assert not_used == []
    assert fast.status == general.status == "ok"
    np.testing.assert_array_equal(fast.data, general.data)
    assert fast.n_instance_steps == general.n_instance_steps


@pytest.mark.parametrize("fast", [True, False])
def test_should_stop_is_asked_at_every_communication_point_and_progress_told_every_1000_rows(
    fast: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    if not fast:
        monkeypatch.setattr(master, "_MAX_PATTERN", 0)  # no pattern: the general loop from row 0

    def instances() -> dict[str, FakeInstance]:
        plant = FakeInstance({"x": 1.0}, {"u": 0.0}, lambda v, t, h: v.update(x=v["x"] + v["u"] * h))
        controller = FakeInstance({"u": 0.0, "t_next": 0.2}, {"x": 0.0}, _drifting_clock(10**9))
        return {"plant": plant, "controller": controller}

    kwargs: dict[str, Any] = {
        "dt": 0.1,
        "step_counts": {"plant": 1, "controller": 2},
        "order": ["controller", "plant"],
    }
    done: list[int] = []
    never = _Asked(stop_after=None)
    result = _run(instances(), n_steps=2500, should_stop=never, progress=done.append, **kwargs)
    assert result.status == "ok"
    assert never.calls == 2501  # every row is a communication point here, the last one included
    assert done == [1000, 2000]
    with pytest.raises(master.Interrupted, match=r"^stopped at t = 0\.30000000000000004 s$"):  # t_3 = 3·0.1
        _run(instances(), n_steps=10, should_stop=_Asked(stop_after=3), **kwargs)


class _Asked:
    """A ``should_stop`` that counts its calls and says True after ``stop_after`` of them."""

    def __init__(self, stop_after: int | None) -> None:
        self.calls, self._stop_after = 0, stop_after

    def __call__(self) -> bool:
        self.calls += 1
        return self._stop_after is not None and self.calls > self._stop_after


# -- errors name the instance they came from ---------------------------------------------------------------


def test_a_step_that_does_not_advance_blames_the_instance_that_asked_for_it() -> None:
    """The controller asks to end its second step where it already is; the plant did nothing wrong."""
    plant = FakeInstance({"x": 0.0}, {"u": 0.0})
    controller = FakeInstance({"u": 0.0, "t_next": 0.1}, {"x": 0.0})  # never moves t_next on
    result = _run(
        {"plant": plant, "controller": controller},
        [Connection("plant.x", "controller.x"), Connection("controller.u", "plant.u")],
        dt=0.1,
        n_steps=4,
        step_counts={"plant": 1, "controller": 1},
        order=["controller", "plant"],
    )
    assert result.status == "failed"
    assert result.message == "controller: asks for its next step to end at t = 0.1 s, not after t = 0.1 s"
    assert result.failed_instance == "controller"
    assert [t for t, _, _ in controller.calls] == [0.0]  # it stepped once, to 0.1


def _failing(exchange: str, raised: FmuError, at: float, off_grid: bool) -> master.SimulationResult:
    def plant_step(v: dict[str, float], t: float, h: float) -> None:
        if t >= at - 1e-12:
            raise raised
        v["x"] += 1

    plant = FakeInstance({"x": 0.0}, {"u": 0.0}, plant_step)
    shift = 0.05 if off_grid else 0.0  # off the grid: the general loop
    controller = FakeInstance({"u": 0.0, "t_next": 0.1 + shift}, {"x": 0.0}, _count_and_clock_u(shift))
    return _run(
        {"plant": plant, "controller": controller},
        [Connection("plant.x", "controller.x"), Connection("controller.u", "plant.u")],
        dt=0.1,
        n_steps=10,
        step_counts={"plant": 1, "controller": 1},
        order=["controller", "plant"],
        exchange=exchange,
    )


def _count_and_clock_u(shift: float) -> Callable[[dict[str, float], float, float], None]:
    def step(v: dict[str, float], t: float, h: float) -> None:
        v["u"] += 1
        k = round((t + h - shift) / 0.1)
        v["t_next"] = (k + 1) * 0.1 + shift

    return step


@pytest.mark.parametrize("exchange", ["gauss-seidel", "jacobi"])
@pytest.mark.parametrize("off_grid", [False, True])
@pytest.mark.parametrize(
    "raised",
    [FmuError("fmi2DoStep at t = 0.3 s returned ERROR"), FmuError("fmi2DoStep failed", instance="robot")],
)
def test_a_failing_step_names_the_instance_and_keeps_the_rows(exchange: str, off_grid: bool, raised: FmuError) -> None:
    """The plant fails in its step from 0.3 s: named by its key in ``instances``, rows up to t = 0.3 s kept."""
    result = _failing(exchange, raised, at=0.3, off_grid=off_grid)
    assert result.status == "failed"
    assert result.failed_instance == "plant"
    assert result.message == f"plant: {raised}"
    np.testing.assert_array_equal(result.column("time"), [0.0, 0.1, 0.2, 3 * 0.1])  # 0.3: a grid point, valid
