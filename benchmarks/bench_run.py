"""Speed of the co-simulation against the same equations in a plain Python loop, in one run.

    python benchmarks/bench_run.py [--repeat N]

Prints, side by side: the wall time of the co-simulated 32 s circle at dt = 0.01
(``cosim.experiment.run``: load both FMUs, initialise, 3200 communication steps,
metrics), the same sampled loop with no FMI (``tests/reference.py``'s
``monolithic``: same model functions, same steps), their ratio, and the end-to-end
time of ``cosim run --dt 0.01 --no-plot`` in a fresh interpreter.  Best of
``--repeat`` interleaved runs each; the machine is noisy, the minimum is the stablest figure.

Then the cost of one base step in thread CPU time (``time.thread_time``, so that
other processes on the machine count less), minimum of ``3 * --repeat``
interleaved runs: ``cosim.master.simulate`` on two initialised FMUs; the
*six-call floor*, a bare loop over the same kind of initialised instances making
only the six FMI calls of a step (set inputs, do step, get outputs, for each FMU,
through the ``RealPort``/``stepper`` objects of ``cosim.fmu``); the same loop
also writing ``simulate``'s rows (checked bit-identical to them, every run); and
the plain Python loop; with the ratios.
"""

from __future__ import annotations

import argparse
import operator
import struct
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from reference import monolithic

from cosim.build import ensure_fmus
from cosim.config import RunConfig
from cosim.experiment import run
from cosim.fmu import FmuInstance
from cosim.master import SimulationResult, simulate
from cosim.mk_system import MK

DT, N_STEPS = 0.01, 3200  # the paper's circle: 32 s at 10 ms
PER_STEP_ROUNDS = 3  # per-step measurements in each interleaved round (they are short: more samples)


def timed(f: Callable[[], Any]) -> float:
    t0 = time.perf_counter()
    f()
    return time.perf_counter() - t0


def _instances(stack: ExitStack, fmus: dict[str, Path]) -> dict[str, FmuInstance]:
    """Plant and controller, initialised as ``run(RunConfig(dt=DT))`` does (the controller's Ts is DT)."""
    instances = {name: stack.enter_context(FmuInstance(fmus[name], name)) for name in ("plant", "controller")}
    instances["plant"].initialize({}, 0.0, N_STEPS * DT)
    instances["controller"].initialize({"Ts": DT}, 0.0, N_STEPS * DT)
    return instances


def master_step(fmus: dict[str, Path]) -> tuple[float, SimulationResult]:
    """Thread CPU time of ``simulate()`` per base step [s], and its result."""
    with ExitStack() as stack:
        instances = _instances(stack, fmus)
        t0 = time.thread_time()
        sim = simulate(
            instances,
            MK.connections,
            dt=DT,
            n_steps=N_STEPS,
            step_counts={"plant": 1, "controller": 1},
            order=MK.order,
        )
        return (time.thread_time() - t0) / N_STEPS, sim


def six_calls(fmus: dict[str, Path], rows: bool = False) -> tuple[float, np.ndarray | None]:
    """Thread CPU time per base step [s] of the six FMI calls alone, and with ``rows`` the rows.

    Gauss-Seidel, controller first, as ``simulate`` does: the controller to the
    next grid point (its ``t_next``; ``t_{k+1} - t_k``), the plant by ``dt``.  With
    ``rows``, each step also writes ``simulate``'s row (time, then each instance's
    outputs as seen at ``t_k`` and the inputs applied from ``t_k``) into a
    preallocated array, the way :class:`cosim.master.Recorder` does.
    """
    with ExitStack() as stack:
        instances = _instances(stack, fmus)
        plant, ctl = instances["plant"], instances["controller"]
        p_out, c_out = plant.names("output"), ctl.names("output")
        p_get, c_get = plant.real_port(p_out).get, ctl.real_port(c_out).get
        p_in, c_in = plant.real_port(plant.names("input")), ctl.real_port(ctl.names("input"))
        p_set, c_set = p_in.set, c_in.set
        p_step, c_step = plant.stepper(), ctl.stepper()
        c_feed = operator.itemgetter(*[p_out.index(v) for v in ctl.names("input")])  # all from the plant
        p_feed = operator.itemgetter(*[c_out.index(v) for v in plant.names("input")])  # all from the controller
        po, co, pi, ci = p_get(), c_get(), p_in.get(), c_in.get()
        width = 1 + len(po) + len(pi) + len(co) + len(ci)
        data = np.empty((N_STEPS + 1, width))
        pack, buffer, size = struct.Struct(f"@{width}d").pack_into, data.data.cast("B"), 8 * width
        t0 = time.thread_time()
        if not rows:
            for k in range(N_STEPS):
                t, t1 = k * DT, (k + 1) * DT
                c_set(c_feed(po))
                c_step(t, t1 - t)
                co = c_get()
                p_set(p_feed(co))
                p_step(t, DT)
                po = p_get()
        else:
            for k in range(N_STEPS):
                t, t1 = k * DT, (k + 1) * DT
                seen_p, seen_c = po, co
                ci = c_feed(po)
                c_set(ci)
                c_step(t, t1 - t)
                co = c_get()
                pi = p_feed(co)
                p_set(pi)
                p_step(t, DT)
                po = p_get()
                pack(buffer, size * k, t, *seen_p, *pi, *seen_c, *ci)
            pack(buffer, size * N_STEPS, N_STEPS * DT, *po, *pi, *co, *ci)  # the last applied inputs repeated
        return (time.thread_time() - t0) / N_STEPS, data if rows else None


def plain_step() -> float:
    """Thread CPU time per base step [s] of the plain Python loop."""
    t0 = time.thread_time()
    monolithic(dt=DT, n_steps=N_STEPS)
    return (time.thread_time() - t0) / N_STEPS


def check_six_calls(fmus: dict[str, Path], sim: SimulationResult) -> None:
    """The six calls with rows give ``simulate``'s rows to the bit: same calls, same arguments, same rows."""
    _, data = six_calls(fmus, rows=True)
    if not np.array_equal(sim.data, data):
        raise SystemExit("the six-call loop differs from simulate()")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=9)
    args = parser.parse_args()
    fmus = ensure_fmus()
    config, one_step = RunConfig(dt=DT), RunConfig(dt=DT, stop_time=DT)
    run(config, fmus)  # warm up: imports, page cache
    _, sim = master_step(fmus)
    check_six_calls(fmus, sim)

    def cli() -> None:
        with tempfile.TemporaryDirectory() as tmp:
            subprocess.run(
                [
                    sys.executable,
                    "-m",
                    "cosim.cli",
                    "run",
                    "--dt",
                    str(DT),
                    "--no-plot",
                    "--out",
                    str(Path(tmp) / "r"),
                ],
                check=True,
                capture_output=True,
            )

    # interleaved, so that a slow spell of the machine hits all of them alike; minimum of each
    times: dict[str, list[float]] = {
        k: [] for k in ("cosim", "plain", "setup", "cli", "master step", "six calls", "six calls + rows", "plain step")
    }
    for _ in range(args.repeat):
        times["cosim"].append(timed(lambda: run(config, fmus)))
        times["plain"].append(timed(lambda: monolithic(dt=DT, n_steps=N_STEPS)))
        times["setup"].append(timed(lambda: run(one_step, fmus)))
        times["cli"].append(timed(cli))
        for _ in range(PER_STEP_ROUNDS):
            per_step, result = master_step(fmus)
            times["master step"].append(per_step)
            times["six calls"].append(six_calls(fmus)[0])
            per_step, data = six_calls(fmus, rows=True)
            times["six calls + rows"].append(per_step)
            times["plain step"].append(plain_step())
            if not (np.array_equal(result.data, sim.data) and np.array_equal(data, sim.data)):
                raise SystemExit("simulate() or the six-call loop gave other rows than in the first run")
    cosim, plain, setup, cli_time = (min(times[k]) for k in ("cosim", "plain", "setup", "cli"))
    master, floor, floor_rows, plain_1 = (
        min(times[k]) for k in ("master step", "six calls", "six calls + rows", "plain step")
    )
    per_step = (cosim - setup - plain) / N_STEPS
    print(f"32 s circle, dt = {DT} s ({N_STEPS} steps), minimum of {args.repeat} interleaved runs")
    print(f"  co-simulation (2 FMUs, fmpy master)   {cosim * 1e3:8.1f} ms")
    print(f"  plain Python loop, no FMI             {plain * 1e3:8.1f} ms")
    print(f"  ratio co-simulation / plain           {cosim / plain:8.2f}")
    print(f"    of which load + initialise + free   {setup * 1e3:8.1f} ms (a 1-step run)")
    print(f"    and FMI exchange per base step      {per_step * 1e6:8.1f} us (2 FMUs: 6 calls)")
    print(f"  `cosim run --dt 0.01 --no-plot`       {cli_time * 1e3:8.1f} ms end to end")
    print(f"one base step, thread CPU time, minimum of {args.repeat * PER_STEP_ROUNDS} interleaved runs")
    print(f"  master, simulate()                    {master * 1e6:8.1f} us")
    print(f"  six FMI calls only                    {floor * 1e6:8.1f} us")
    print(f"  six FMI calls + the same rows         {floor_rows * 1e6:8.1f} us (bit-identical to simulate())")
    print(f"  plain Python loop, no FMI             {plain_1 * 1e6:8.1f} us")
    print(f"  ratio master / six calls              {master / floor:8.3f}")
    print(f"  ratio master / six calls + rows       {master / floor_rows:8.3f}")
    print(f"  ratio master / plain                  {master / plain_1:8.2f}")
    print(f"  ratio six calls / plain               {floor / plain_1:8.2f}")


if __name__ == "__main__":
    main()
