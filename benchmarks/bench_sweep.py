"""Speed of running sweep points in worker processes, locally and on Dask, in one run.

    python benchmarks/bench_sweep.py [--points N] [--overhead-points N] [--predict-points N] [--repeat N]

Prints, side by side:

- the per-point cost beyond the simulation with warm workers: ``--overhead-points``
  points of one base step (``stop_time = dt``) through a ``LocalExecutor`` with one
  worker, the time between consecutive results (scheduling, the pipe both ways,
  instantiate, initialise, free, metrics, the row written to a table) minus the simulation itself (``simulate()``
  of one step on initialised FMUs, measured in this process); and of that the time in
  the worker (``PointResult.wall_time``);
- the same points on a 2-worker ``LocalCluster`` (one thread each), as points per second;
- the paper's circle at ``dt = 0.01`` (32 s, 3200 steps), ``--points`` points: in this
  process (``cosim.experiment.run`` with extracted FMUs, one after the other), with 1 and
  2 local workers (end to end, worker start-up included; and steady state, from the
  first result of each worker to the last result), and on the 2-worker LocalCluster
  (its worker children kept from a warm-up run); the parallel efficiency of 2 local
  workers against 1 (rate with 2 / (2 x rate with 1));
- ``--predict``: the cost of a point's linear prediction (``cosim.sweep.predicted.point_prediction``,
  what the worker adds to each point) against the point's co-simulation (``run`` with extracted
  FMUs), in this process, for the circle (32 s, window [8, 16) s) and the Lissajous figure (128 s
  at Ts = 10 ms, window [64, 128) s): cold (the nominal motion integrated anew, as for the first
  point of a worker or a point with another plant or gains) and warm (it is cached per worker
  process: the points of a Ts or delay sweep share it); and ``--predict-points`` circle points
  through one local worker with and without ``--predict`` (points per second, end to end).

Best (minimum time) of ``--repeat`` interleaved rounds; the machine is shared and
noisy.  The load average at the start and the end is printed with the results.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from collections.abc import Callable
from contextlib import ExitStack
from pathlib import Path

from cosim.build import ensure_fmus
from cosim.config import RunConfig
from cosim.experiment import run
from cosim.fmu import ExtractedFmu, FmuInstance
from cosim.master import simulate
from cosim.mk_system import MK
from cosim.predict import robot
from cosim.sweep.cluster import DaskExecutor
from cosim.sweep.local import LocalExecutor
from cosim.sweep.point import PointResult, PointTask
from cosim.sweep.predicted import point_prediction
from cosim.sweep.table import TableWriter, columns_for

DT = 0.01
CIRCLE = RunConfig(dt=DT)  # the paper's circle: 32 s at 10 ms
ONE_STEP = RunConfig(dt=DT, stop_time=DT)
LISSAJOUS = RunConfig(dt=DT, stop_time=128.0, parameters={"controller": {"trajectory": 2}})
#: the windows of the prediction: the circle's default (its second period), the Lissajous sweep's of the tests
WINDOWS = {"circle": None, "lissajous": (64.0, 128.0)}


class Timeline:
    """When each result came (perf_counter), and the results; each written as a row of a sweep's table."""

    def __init__(self) -> None:
        self.t0 = time.perf_counter()
        self.times: list[float] = []
        self.results: list[PointResult] = []
        self._folder = tempfile.TemporaryDirectory()
        self._table = TableWriter(Path(self._folder.name) / "points.csv", columns_for([]), new=True)

    def done(self, result: PointResult) -> None:
        if result.status != "ok":
            raise SystemExit(f"point {result.index}: {result.status}: {result.reason}")
        row = {"point": result.index, "name": f"point {result.index}", "status": result.status}
        self._table.append({**row, "reason": "", "wall_time": result.wall_time, "digest": "-", **result.metrics})
        self.times.append(time.perf_counter())
        self.results.append(result)

    def end_to_end(self) -> float:
        """Points per second from the call of ``run`` to the last result."""
        return len(self.times) / (self.times[-1] - self.t0)

    def steady(self, workers: int) -> float:
        """Points per second from the first result of each worker to the last result."""
        return (len(self.times) - workers) / (self.times[-1] - self.times[workers - 1])

    def gap(self) -> float:
        """Median time between consecutive results [s] (one worker: the per-point time)."""
        return statistics.median(b - a for a, b in zip(self.times, self.times[1:], strict=False))


def tasks(config: RunConfig, n: int, predict: bool = False) -> list[PointTask]:
    return [PointTask(i, config.to_dict(), predict=predict) for i in range(n)]


def prediction_cost(fmus: dict[str, Path]) -> dict[str, float]:
    """One co-simulation and one prediction (cold, warm) of the circle and the Lissajous figure [s]."""
    out: dict[str, float] = {}
    with ExitStack() as stack:
        extracted = {name: stack.enter_context(ExtractedFmu(path)) for name, path in fmus.items()}
        run(ONE_STEP, extracted)  # warm
        for name, config in (("circle", CIRCLE), ("lissajous", LISSAJOUS)):
            t0 = time.perf_counter()
            run(config, extracted)
            out[f"{name} run"] = time.perf_counter() - t0
            robot.nominal.cache_clear()
            t0 = time.perf_counter()
            predicted = point_prediction(config, WINDOWS[name])
            out[f"{name} cold"] = time.perf_counter() - t0
            if predicted["predicted.note"]:
                raise SystemExit(f"{name}: no prediction: {predicted['predicted.note']}")
            t0 = time.perf_counter()
            point_prediction(config, WINDOWS[name])
            out[f"{name} warm"] = time.perf_counter() - t0
    return out


def one_step_simulation(fmus: dict[str, Path], repeat: int = 200) -> float:
    """Minimum wall time [s] of ``simulate()`` for one base step on initialised FMUs."""
    best = float("inf")
    with ExitStack() as stack:
        extracted = {name: stack.enter_context(ExtractedFmu(path)) for name, path in fmus.items()}
        for _ in range(repeat):
            with (
                FmuInstance(extracted["plant"], "plant") as plant,
                FmuInstance(extracted["controller"], "controller") as ctl,
            ):
                plant.initialize({}, 0.0, DT)
                ctl.initialize({"Ts": DT}, 0.0, DT)
                t0 = time.perf_counter()
                simulate(
                    {"plant": plant, "controller": ctl},
                    MK.connections,
                    dt=DT,
                    n_steps=1,
                    step_counts={"plant": 1, "controller": 1},
                    order=MK.order,
                )
                best = min(best, time.perf_counter() - t0)
    return best


def in_process(fmus: dict[str, Path], n: int) -> float:
    """Points per second of the circle run one after the other in this process (FMUs extracted once)."""
    with ExitStack() as stack:
        extracted = {name: stack.enter_context(ExtractedFmu(path)) for name, path in fmus.items()}
        run(ONE_STEP, extracted)  # warm
        t0 = time.perf_counter()
        for _ in range(n):
            run(CIRCLE, extracted)
        return n / (time.perf_counter() - t0)


def timed(execute: Callable[[list[PointTask], Callable[[PointResult], None]], None], todo: list[PointTask]) -> Timeline:
    line = Timeline()
    execute(todo, line.done)
    return line


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=16, help="circle points per measurement")
    parser.add_argument("--overhead-points", type=int, default=200, help="one-step points per measurement")
    parser.add_argument("--predict-points", type=int, default=16, help="circle points with and without --predict")
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    from distributed import LocalCluster

    fmus = ensure_fmus()
    load = os.getloadavg()
    sim_1 = one_step_simulation(fmus)
    best: dict[str, float] = {}
    worker_1: list[float] = []

    def keep(key: str, value: float, larger: bool = True) -> None:
        best[key] = max(best.get(key, value), value) if larger else min(best.get(key, value), value)

    with (
        LocalCluster(n_workers=2, processes=True, threads_per_worker=1, dashboard_address=None) as cluster,
        DaskExecutor(cluster.scheduler_address, fmus) as dask,
    ):
        dask.run(tasks(ONE_STEP, 4), lambda r: None)  # start the children of both Dask workers
        for _ in range(args.repeat):
            local_1 = LocalExecutor(fmus, workers=1)
            line = timed(local_1.run, tasks(ONE_STEP, args.overhead_points))
            keep("per point", line.gap(), larger=False)
            worker_1.extend(r.wall_time for r in line.results[1:])
            keep("dask 1-step", timed(dask.run, tasks(ONE_STEP, args.overhead_points)).end_to_end())
            keep("in process", in_process(fmus, args.points))
            for workers in (1, 2):
                line = timed(LocalExecutor(fmus, workers=workers).run, tasks(CIRCLE, args.points))
                keep(f"local {workers} e2e", line.end_to_end())
                keep(f"local {workers} steady", line.steady(workers))
            keep("dask", timed(dask.run, tasks(CIRCLE, args.points)).end_to_end())
            for key, value in prediction_cost(fmus).items():
                keep(key, value, larger=False)
            for predict in (False, True):
                line = timed(LocalExecutor(fmus, workers=1).run, tasks(CIRCLE, args.predict_points, predict))
                keep(f"local 1 predict={predict}", line.end_to_end())
    load_end = os.getloadavg()
    per_point, in_worker = best["per point"], statistics.median(worker_1)
    print(f"machine: {os.cpu_count()} CPUs; load average {load[0]:.2f} at the start, {load_end[0]:.2f} at the end")
    print(
        f"per-point cost, warm worker, one-step points (dt = {DT} s), {args.overhead_points} points, "
        f"best of {args.repeat}"
    )
    print(f"  time per point, 1 local worker         {per_point * 1e3:8.2f} ms (median gap between results)")
    print(f"    of which in the worker                {in_worker * 1e3:8.2f} ms (PointResult.wall_time, median)")
    print(f"    of which the simulation (1 step)      {sim_1 * 1e3:8.3f} ms (simulate(), in this process)")
    print(f"  overhead beyond the simulation          {(per_point - sim_1) * 1e3:8.2f} ms")
    print(f"  one-step points, 2-worker LocalCluster  {best['dask 1-step']:8.1f} points/s")
    print(f"the paper's circle, dt = {DT} s (3200 steps), {args.points} points, best of {args.repeat}")
    print(f"  in this process, one after the other    {best['in process']:8.2f} points/s")
    for workers in (1, 2):
        print(
            f"  local, {workers} worker{'s' if workers > 1 else ' '}                        "
            f"{best[f'local {workers} e2e']:8.2f} points/s end to end, "
            f"{best[f'local {workers} steady']:.2f} steady"
        )
    print(f"  2-worker LocalCluster (warm children)   {best['dask']:8.2f} points/s end to end")
    eff_e2e = best["local 2 e2e"] / (2 * best["local 1 e2e"])
    eff_steady = best["local 2 steady"] / (2 * best["local 1 steady"])
    print(
        f"  parallel efficiency, 2 local vs 1       {100 * eff_e2e:8.1f} % end to end, {100 * eff_steady:.1f} % steady"
    )
    print(f"--predict: a point's prediction against its co-simulation, in this process, best of {args.repeat}")
    for name, what in (("circle", "circle, 32 s, dt = 0.01 s"), ("lissajous", "Lissajous, 128 s, Ts = 0.01 s")):
        sim, cold, warm = best[f"{name} run"], best[f"{name} cold"], best[f"{name} warm"]
        print(
            f"  {what:30} co-simulation {sim * 1e3:7.0f} ms, prediction {cold * 1e3:6.0f} ms cold "
            f"({cold / sim:.2f} x), {warm * 1e3:6.0f} ms warm ({warm / sim:.2f} x)"
        )
    plain, predicted = best["local 1 predict=False"], best["local 1 predict=True"]
    print(
        f"  circle, 1 local worker, {args.predict_points} points: {plain:.2f} points/s without --predict, "
        f"{predicted:.2f} with ({plain / predicted:.2f} x the time per point)"
    )


if __name__ == "__main__":
    main()
