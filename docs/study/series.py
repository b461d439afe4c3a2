"""Tracking error |zeta - zeta_d| and body angle alpha against time: the simplified and the full plant side by side.

The paper's simplified controller (alpha = 0 in its model) on the simplified plant and on the full plant
(the body swinging about the axle), with true-state feedback and with odometry (11) on 4096 counts/rev
encoders, for each trajectory and controller period asked for; the paper's gains and parameters.
Every run goes through the project's public API (:func:`cosim.run`), as ``cosim run`` would do it::

    python docs/study/series.py --out docs/study/full
    python docs/study/series.py --out /tmp/short --stop-time 2 --periods 0.04 --trajectories lissajous

For each trajectory and period it writes, into ``--out`` (created if missing; its own files are replaced,
each written whole to a temporary name first):

- ``series-TRAJECTORY-TSms.png``: |zeta - zeta_d| [m] (log scale) and alpha [rad] against time [s], one
  column per plant, one line per feedback; the dotted lines bound the window of the metrics;
- ``series-TRAJECTORY-TSms.csv``: what the figure draws, ``time`` then ``PLANT/FEEDBACK/error`` [m] and
  ``PLANT/FEEDBACK/alpha`` [rad] per run (17 significant digits; empty after a run that failed);

and ``series.json``: every run's configuration (as :meth:`cosim.RunConfig.to_dict`), its status, and its
metrics (``error_rms_window`` over the window below, ``error_rms`` and the alpha metrics of ``metrics.json``,
and how the body swings and the torque moves: :func:`swing`).

Bad arguments are one line on stderr and exit code 2, before anything runs; a run that fails (the body
falling over) is drawn up to where it stopped and is said so in ``series.json`` (exit code 1).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

#: The window [s] of ``error_rms_window``, as the sweeps have it: after the start-up, before the reference stops.
WINDOWS = {"circle": (10.0, 24.0), "lissajous": (10.0, 192.0)}
PLANTS = ("simplified", "full")
#: controller.feedback, controller.encoder_counts, the legend's label
FEEDBACKS = (("ideal", 0, "true state"), ("odometry", 4096, "odometry (11), 4096 counts/rev encoders"))
H_MAX = 0.002  # [s] the full model's rule (README), on both plants as in the sweeps
FLOOR = 1e-15  # [m] errors below it are drawn at it on the log scale (the CSV keeps them)
DT = 0.01  # [s] the base step: the rows, as in gains.toml and lissajous.toml


@dataclass(frozen=True)
class Series:
    """One run's rows: time [s], |zeta - zeta_d| [m], alpha [rad]; its status and metrics."""

    plant: str
    feedback: str
    config: dict[str, Any]
    status: str
    message: str
    time: np.ndarray
    error: np.ndarray
    alpha: np.ndarray
    metrics: dict[str, Any]

    @property
    def key(self) -> str:
        return f"{self.plant}/{self.feedback}"


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        _fail(message)


def _fail(message: str) -> NoReturn:
    print(f"series.py: {message}", file=sys.stderr)
    raise SystemExit(2)


def _numbers(name: str, text: str) -> list[float]:
    values = []
    for item in text.split(","):
        try:
            value = float(item)
        except ValueError:
            _fail(f"--{name} {text!r}: {item.strip()!r} is not a number")
        if not (math.isfinite(value) and value > 0):
            _fail(f"--{name} {text!r}: {item.strip()!r} is not allowed; it must be a finite number > 0")
        values.append(value)
    return values


def _parse(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = _Parser(prog="series.py", description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True, type=Path, help="folder of the figures, tables and series.json")
    parser.add_argument("--periods", default="0.01,0.04", help="controller periods Ts [s], comma-separated")
    parser.add_argument("--trajectories", default="circle,lissajous", help="circle and/or lissajous")
    parser.add_argument("--stop-time", default=None, help="end of every run [s] (default: the trajectory's)")
    args = parser.parse_args(argv)
    args.periods = _numbers("periods", args.periods)
    args.stop_time = None if args.stop_time is None else _numbers("stop-time", args.stop_time)
    if args.stop_time is not None and len(args.stop_time) != 1:
        _fail(f"--stop-time {','.join(map(str, args.stop_time))}: give one stop time")
    args.stop_time = None if args.stop_time is None else args.stop_time[0]
    args.trajectories = [t.strip() for t in args.trajectories.split(",")]
    for trajectory in args.trajectories:
        if trajectory not in WINDOWS:
            _fail(f"--trajectories: {trajectory!r} is not a trajectory; choose from: {', '.join(WINDOWS)}")
    if len(set(args.trajectories)) != len(args.trajectories) or len(set(args.periods)) != len(args.periods):
        _fail("--trajectories and --periods: each value once")
    if args.out.exists() and not args.out.is_dir():
        _fail(f"--out {str(args.out)!r} is not a folder")
    return args


def configurations(trajectory: str, ts: float, stop_time: float | None) -> list[tuple[str, str, Any]]:
    """``(plant, feedback, RunConfig)`` of the four runs of one figure; a ConfigError for a bad one."""
    from cosim import RunConfig
    from cosim.config import parse_value

    runs = []
    for plant in PLANTS:
        for feedback, counts, _ in FEEDBACKS:
            parameters = {
                "plant": {"model": parse_value("plant", "model", plant), "h_max": H_MAX},
                "controller": {
                    "trajectory": parse_value("controller", "trajectory", trajectory),
                    "feedback": parse_value("controller", "feedback", feedback),
                    "encoder_counts": counts,
                },
            }
            config = RunConfig(dt=DT, stop_time=stop_time, steps={"controller": ts}, parameters=parameters)
            runs.append((plant, feedback, config))
    return runs


def swing(
    time: np.ndarray, alpha: np.ndarray, u1: np.ndarray, ts: float, window: tuple[float, float]
) -> dict[str, Any]:
    """How the body swings and the torque moves: the numbers ``series.json`` adds to the run's metrics.

    ``alpha_envelope``: ``[start, stop, largest |alpha|]`` [s, s, rad] over consecutive 2 s intervals from 0;
    ``alpha_frequency`` [rad/s]: pi times the number of crossings of alpha's mean in the window, less one, over
    the time from the first to the last crossing (None with fewer than three); ``torque_reversals``: the share
    of the controller's samples in the window whose torque ``u1`` (the plant's input row at the sample) has
    the opposite sign of the sample before (1 for a torque that alternates every sample, at pi/Ts rad/s);
    ``torque_reversal_spans``: the same share over each 2 s interval of ``alpha_envelope``.
    """
    envelope = []
    for k in range(math.ceil(time[-1] / 2.0)):
        inside = (time >= 2.0 * k) & (time < 2.0 * (k + 1))
        if inside.any():
            envelope.append([2.0 * k, 2.0 * (k + 1), float(np.max(np.abs(alpha[inside])))])
    start, stop = window
    inside = (time >= start) & (time < stop)
    frequency = None
    if inside.sum() > 2:
        a = alpha[inside] - np.mean(alpha[inside])
        crossings = np.flatnonzero(np.sign(a[1:]) != np.sign(a[:-1]))
        if crossings.size >= 3:
            t = time[inside]
            frequency = math.pi * (crossings.size - 1) / float(t[crossings[-1]] - t[crossings[0]])
    step = round(ts / float(time[1] - time[0]))  # rows per controller period
    at, u = time[::step], u1[::step]  # the torque of each sample, at its instant

    def reversals(start: float, stop: float) -> float | None:
        samples = u[(at >= start) & (at < stop)]
        return float(np.mean(samples[1:] * samples[:-1] < 0)) if samples.size > 1 else None

    return {
        "alpha_envelope": envelope,
        "alpha_frequency": frequency,
        "torque_reversals": reversals(start, stop),
        "torque_reversal_spans": [[a, b, reversals(a, b)] for a, b, _ in envelope],
    }


def simulate(trajectory: str, plant: str, feedback: str, config: Any, fmus: Any) -> Series:
    """Run one configuration and keep what the figure draws."""
    from cosim import run
    from cosim.mk_metrics import tracking_error, window_rms

    result = run(config, fmus)
    ts = config.step_counts["controller"] * config.dt
    sim = result.simulation
    values = config.values()
    e, delta = float(values["controller"]["e"]), float(values["controller"]["delta"])
    start, stop = WINDOWS[trajectory]
    metrics = {key: result.metrics[key] for key in ("alpha_max", "alpha_rms", "alpha_beyond_fraction", "error_rms")}
    metrics["error_rms_window"] = window_rms(sim, values, start, stop)
    metrics.update(swing(sim.column("time"), sim.column("plant.alpha_body"), sim.column("plant.u1"), ts, (start, stop)))
    return Series(
        plant=plant,
        feedback=feedback,
        config=config.to_dict(),
        status=sim.status,
        message=sim.message or "",
        time=sim.column("time"),
        error=tracking_error(sim, trajectory, e, delta),
        alpha=sim.column("plant.alpha_body"),
        metrics=metrics,
    )


def columns(runs: Sequence[Series]) -> dict[str, np.ndarray]:
    """The table of one figure: ``time`` (the longest run's) and each run's error and alpha, NaN past its end."""
    time = max((s.time for s in runs), key=len)
    table = {"time": time}
    for s in runs:
        for name, values in (("error", s.error), ("alpha", s.alpha)):
            column = np.full(len(time), np.nan)
            column[: len(values)] = values
            table[f"{s.key}/{name}"] = column
    return table


def figure(table: dict[str, np.ndarray], title: str, window: tuple[float, float]) -> Any:
    """|zeta - zeta_d| and alpha against time, a column per plant, a line per feedback, from ``table``."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 6.5), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, len(PLANTS), sharex=True, sharey="row", squeeze=False)
    time = table["time"]
    for j, plant in enumerate(PLANTS):
        top, bottom = axes[0][j], axes[1][j]
        for (feedback, _, label), style in zip(FEEDBACKS, ("-", "--"), strict=True):
            error = table[f"{plant}/{feedback}/error"]
            top.plot(time, np.maximum(error, FLOOR), style, lw=0.8, label=label)
            bottom.plot(time, table[f"{plant}/{feedback}/alpha"], style, lw=0.8, label=label)
        top.set_yscale("log")
        top.set_title(f"{plant} plant")
        bottom.set_xlabel("time t [s]")
        for ax in (top, bottom):
            edges = [edge for edge in window if edge <= time[-1]]  # only those within the run
            for k, edge in enumerate(edges):
                ax.axvline(edge, color="0.5", ls=":", lw=0.8, label="window of the metrics" if k == 0 else None)
            ax.grid(True, lw=0.3)
    axes[0][0].set_ylabel("tracking error |ζ − ζ_d| [m]")
    axes[1][0].set_ylabel("body angle α [rad]")
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncols=len(labels))
    fig.suptitle(title)
    return fig


def _atomic(path: Path, write: Any) -> None:
    """Write ``path`` whole: into a temporary file of its folder, then renamed over it."""
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".partial")
    os.close(handle)
    try:
        write(Path(temporary))
        os.chmod(temporary, 0o644)
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise


def _write_csv(path: Path, table: dict[str, np.ndarray]) -> None:
    names = list(table)
    with path.open("w", encoding="utf-8") as f:
        f.write(",".join(names) + "\n")
        for row in zip(*(table[n] for n in names), strict=True):
            f.write(",".join("" if math.isnan(v) else repr(float(v)) for v in row) + "\n")


def main(argv: Sequence[str] | None = None) -> int:
    """Run, draw and write the series; 0 if every run finished, 1 if one failed, 2 for bad arguments."""
    args = _parse(argv)
    from cosim import ConfigError, ensure_fmus

    try:
        plan = [
            (trajectory, ts, configurations(trajectory, ts, args.stop_time))
            for trajectory in args.trajectories
            for ts in args.periods
        ]
    except ConfigError as err:
        _fail(str(err))
    try:
        args.out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        _fail(f"--out {str(args.out)!r} cannot be made: {err.strerror or err}")
    fmus = ensure_fmus()
    summary = []
    for trajectory, ts, runs in plan:
        series = []
        for plant, feedback, config in runs:
            print(f"series.py: {trajectory}, Ts = {ts * 1e3:g} ms, {plant} plant, {feedback}", file=sys.stderr)
            series.append(simulate(trajectory, plant, feedback, config, fmus))
        table = columns(series)
        stem = f"series-{trajectory}-{ts * 1e3:g}ms"
        name = {"circle": "circle (12)", "lissajous": "Lissajous figure (13)"}[trajectory]
        title = (
            f"The paper's {name}, Ts = {ts * 1e3:g} ms, K0 = 10, K1 = 5: "
            "the simplified controller (α = 0 in its model) on each plant"
        )
        fig = figure(table, title, WINDOWS[trajectory])
        _atomic(args.out / f"{stem}.csv", lambda p, t=table: _write_csv(p, t))
        _atomic(args.out / f"{stem}.png", lambda p, f=fig: f.savefig(p, format="png", dpi=100))
        for s in series:
            summary.append(
                {
                    "figure": f"{stem}.png",
                    "trajectory": trajectory,
                    "Ts": ts,
                    "plant": s.plant,
                    "feedback": s.feedback,
                    "window": list(WINDOWS[trajectory]),
                    "status": s.status,
                    "message": s.message,
                    "config": s.config,
                    "metrics": s.metrics,
                }
            )
    text = json.dumps({"runs": summary}, indent=1, allow_nan=False) + "\n"
    _atomic(args.out / "series.json", lambda p: p.write_text(text, encoding="utf-8"))
    failed = [r for r in summary if r["status"] != "ok"]
    for r in failed:
        print(f"series.py: {r['trajectory']} {r['plant']} {r['feedback']} failed: {r['message']}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
