"""Hostile tests of the master's schedule: defects found by attacking cosim/master.py's contract.

Each test fails because of a defect in the product code; its docstring says what the
contract (cosim/master.py's module docstring, :func:`cosim.master.simulate`'s and
:class:`cosim.master.Schedule`'s) promises and why.
"""

from __future__ import annotations

import pytest
from test_schedule import FakeInstance

from cosim.master import Schedule, simulate
from fmu_src.mk_onboard import SampleClock


def test_a_grid_step_never_ends_after_the_stop_time() -> None:
    """n_steps = 10 with a step count of 3 and no event-driven instance: the last step runs to 1.2 s.

    ``simulate`` documents "every n_steps must be a multiple of each step count" but does
    not check it, and ``Schedule`` does not cut a grid step at the stop time: the
    instance steps [0.9, 1.2) and the final row, time 1.0 s, records its output at
    1.2 s (against "an output column holds the output as the master sees it at t_k,
    after the instance's step that ended at or before t_k").  With an event-driven
    instance in the run the same step *is* cut at the stop time (its events are
    clipped to it), so the behaviour depends on an unrelated instance.  Expected:
    either a ValueError up front, or no step that ends after the stop time.
    """
    a = FakeInstance({"x": 0.0}, {}, lambda v, t, h: v.update(x=t + h))  # x: where its last step ended
    try:
        result = simulate({"a": a}, [], dt=0.1, n_steps=10, step_counts={"a": 3}, order=["a"])
    except ValueError:
        return  # refusing the documented precondition is fine
    assert result.status == "ok"
    assert max(t + h for t, h, _ in a.calls) <= 1.0 + 1e-12  # actual: 0.9 + 0.3 = 1.2
    assert result.column("a.x")[-1] == pytest.approx(1.0)  # actual: 1.2 in the row of t = 1.0 s


@pytest.mark.parametrize("m", [640012, 640016])
def test_a_periodic_controller_stays_on_the_grid_in_a_long_run(m: int) -> None:
    """dt = 1e-5 s, a 10-step (1e-4 s) controller: its m-th sample at 64.0012 s is not snapped to row 10·m.

    The contract: "An event time within 1e-9·dt of a grid point is that grid point, so a
    periodic controller steps on the grid exactly."  The onboard clock's instant
    ``m·Ts`` (``SampleClock.sample_time``, Ts = 10·dt as ``RunConfig`` sets it) and the
    row time ``t0 + 10m·dt`` differ by round-off of one ulp of t; past about 4.5·10^6
    base steps (t ≈ 4.5e6·dt) one ulp of t exceeds the absolute tolerance 1e-9·dt, so
    the snap fails: the sample becomes a communication point of its own one ulp off
    the row, the plant gets a step of h = 1.4e-14 s, the fast path hands over to the
    general loop for the rest of the run (from there on about one sample in six misses
    its row).  Expected: the ideal clock's instants snap to the grid however long the
    run (a tolerance that is not below the float spacing at t).
    """
    dt, n = 1e-5, 10
    schedule = Schedule({"c": n, "p": 1}, ["c", "p"], {"c"}, dt=dt, n_steps=10_000_000)
    t_sample = SampleClock(n * dt).sample_time(m)
    assert schedule.snap(t_sample) == schedule.row_time(m * n)
    # what follows in the schedule: every communication point up to the sample is a row, the sample too
    schedule.resume((m - 1) * n)
    schedule.advance(schedule.plan(schedule.due(), {"c": t_sample}))
    while "c" not in schedule.due():
        assert schedule.at_row
        schedule.advance(schedule.plan(schedule.due(), {}))
    assert schedule.at_row  # actual: t = 64.0012, one ulp before the row; the plant's next step is 1.4e-14 s
    assert schedule.t == schedule.row_time(m * n)
