"""Cost of ``run.png``: the old figure (pyplot, constrained layout, mathtext) against ``cosim.plots``, in one run.

    python benchmarks/bench_plot.py [--repeat N] [--profile]

Each measurement runs in a fresh interpreter, as ``cosim run`` does: it loads a
run (the 32 s circle at dt = 0.01, and the same at dt = 0.001 for a long one,
simulated once up front), then times the plotting imports and the drawing of
the first figure (build, draw, PNG).  ``old`` is the ``plot_run`` of commit
1679bf9, copied below; ``new`` is :func:`cosim.plots.plot_run`.  Then ``cosim run
--dt 0.01`` end to end: with the old plot, the new one drawn in-process after the run and by
the forked painter (:mod:`cosim.painter`, which imports matplotlib while the run simulates), and ``--no-plot``.
Everything interleaved; minimum of ``--repeat`` runs each (the machine is
noisy, the minimum is the stablest figure).  ``--profile`` prints where the new
figure's first drawing spends its time.
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import subprocess
import sys
import tempfile
import time
import types
from pathlib import Path


def old_plot_run(result, path) -> None:
    """``cosim.plots.plot_run`` as of commit 1679bf9: its body verbatim, its module's imports moved in."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from cosim.mk_metrics import reference, true_control_point

    sim = result.simulation
    t = sim.column("time")
    values = result.config.values()
    e, delta = float(values["controller"]["e"]), float(values["controller"]["delta"])
    x, y = sim.column("plant.x"), sim.column("plant.y")
    zeta = true_control_point(sim, e, delta)
    ref = reference(t, result.config.resolved()["trajectory"])
    err = np.hypot(*(zeta - ref).T)

    fig, (ax_path, ax_err, ax_u) = plt.subplots(1, 3, figsize=(15, 4.6), layout="constrained")
    ax_path.plot(ref[:, 0], ref[:, 1], "k--", lw=1, label=r"reference $\zeta_d$")
    ax_path.plot(zeta[:, 0], zeta[:, 1], "C0", lw=1.4, label=r"control point $\zeta$")
    ax_path.plot(x, y, "C1", lw=0.8, alpha=0.7, label="axle centre (x, y)")
    ax_path.set(xlabel="x [m]", ylabel="y [m]", title="path", aspect="equal")
    ax_path.legend(loc="best", fontsize=8)
    ax_err.plot(t, zeta[:, 0] - ref[:, 0], label=r"$\zeta_1 - \zeta_{1d}$")
    ax_err.plot(t, zeta[:, 1] - ref[:, 1], label=r"$\zeta_2 - \zeta_{2d}$")
    ax_err.plot(t, err, "k", lw=0.8, label=r"$|\zeta - \zeta_d|$")
    ax_err.set(xlabel="t [s]", ylabel="error [m]", title="tracking error")
    ax_err.legend(loc="best", fontsize=8)
    ax_u.step(t, sim.column("plant.u1"), where="post", label="$u_1$")
    ax_u.step(t, sim.column("plant.u2"), where="post", label="$u_2$")
    ax_u.set(xlabel="t [s]", ylabel="torque [N·m]", title="torques applied to the plant")
    ax_u.legend(loc="best", fontsize=8)
    for ax in (ax_path, ax_err, ax_u):
        ax.grid(True, lw=0.3)
    cfg = result.config
    fig.suptitle(
        f"MK robot, {cfg.resolved()['trajectory']}, dt = {cfg.dt:g} s, {cfg.exchange}"
        + ("" if result.ok else f" — FAILED at t = {t[-1]:g} s")
    )
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _child_plot(way: str, data: Path, out: Path, profile: bool) -> None:
    """In a fresh interpreter: load a run, time the plotting imports and the first figure."""
    result = pickle.loads(data.read_bytes())  # imports cosim.experiment (numpy, fmpy), as the CLI has
    t0 = time.perf_counter()
    if way == "old":
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot

        plot = old_plot_run
    else:
        from cosim.plots import plot_run as plot
    t1 = time.perf_counter()
    if profile:
        import cProfile
        import pstats

        with cProfile.Profile() as prof:
            plot(result, out)
        pstats.Stats(prof, stream=sys.stderr).sort_stats("cumulative").print_stats(30)
    else:
        plot(result, out)
    t2 = time.perf_counter()
    print(json.dumps({"import": t1 - t0, "draw": t2 - t1, "size": out.stat().st_size}))


def _child_cli(way: str, out: Path) -> None:
    """``cosim run --dt 0.01``: with the old plot in place of ``cosim.plots``, or the new one without the painter."""
    if way in ("old", "in-process"):  # no fork: the CLI draws in its own process, after the run, as it did
        del os.fork
    if way == "old":
        module = types.ModuleType("cosim.plots")
        module.plot_run = old_plot_run  # type: ignore[attr-defined]
        sys.modules["cosim.plots"] = module
    from cosim.cli import main

    sys.exit(main(["run", "--dt", "0.01", "--out", str(out)]))


def _fresh(*args: str) -> str:
    proc = subprocess.run([sys.executable, __file__, *args], check=True, capture_output=True, text=True)
    if proc.stderr:
        print(proc.stderr, file=sys.stderr)
    return proc.stdout


def _timed_cli(command: list[str]) -> float:
    """Wall time of ``command`` with a new output folder as its last argument."""
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        subprocess.run([*command, str(Path(tmp) / "r")], check=True, capture_output=True)
        return time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=9)
    parser.add_argument("--profile", action="store_true", help="print a profile of the new figure's first drawing")
    parser.add_argument("--child-plot", nargs=3, metavar=("WAY", "RUN", "PNG"), help=argparse.SUPPRESS)
    parser.add_argument("--child-cli", nargs=2, metavar=("WAY", "OUT"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child_plot:
        way, data, png = args.child_plot
        _child_plot(way, Path(data), Path(png), args.profile)
        return
    if args.child_cli:
        way, out = args.child_cli
        _child_cli(way, Path(out))
        return

    from cosim.build import ensure_fmus
    from cosim.config import RunConfig
    from cosim.experiment import run

    fmus = ensure_fmus()
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        runs = {"dt = 0.01 (3201 rows)": 0.01, "dt = 0.001 (32001 rows)": 0.001}
        data = {}
        for label, dt in runs.items():
            data[label] = tmp / f"run-{dt}.pickle"
            data[label].write_bytes(pickle.dumps(run(RunConfig(dt=dt), fmus)))
        if args.profile:
            _fresh("--child-plot", "new", str(data["dt = 0.01 (3201 rows)"]), str(tmp / "p.png"), "--profile")
        cli = {  # each gets "--out DIR" appended
            "old plot": [sys.executable, __file__, "--child-cli", "old"],
            "new plot, in-process": [sys.executable, __file__, "--child-cli", "in-process"],
            "new plot, forked painter": [sys.executable, __file__, "--child-cli", "new"],
            "--no-plot": [sys.executable, "-m", "cosim.cli", "run", "--dt", "0.01", "--no-plot", "--out"],
        }
        times: dict[tuple[str, ...], list[float]] = {}
        sizes: dict[tuple[str, str], int] = {}
        for _ in range(args.repeat):
            for label in runs:
                for way in ("old", "new"):
                    m = json.loads(_fresh("--child-plot", way, str(data[label]), str(tmp / f"{way}.png")))
                    times.setdefault((label, way, "import"), []).append(m["import"])
                    times.setdefault((label, way, "draw"), []).append(m["draw"])
                    times.setdefault((label, way, "total"), []).append(m["import"] + m["draw"])
                    sizes[label, way] = m["size"]
            for name, command in cli.items():
                times.setdefault(("cli", name), []).append(_timed_cli(command))
    best = {key: min(values) for key, values in times.items()}

    print(f"run.png, first figure in a fresh interpreter; minimum of {args.repeat} interleaved runs")
    print(f"  {'':32}{'old':>9}{'new':>9}{'old/new':>9}")
    for label in runs:
        print(f"  {label}")
        for part, what in (
            ("import", "import (pyplot / cosim.plots)"),
            ("draw", "build + draw + PNG"),
            ("total", "plot cost"),
        ):
            old, new = best[label, "old", part], best[label, "new", part]
            print(f"    {what:30}{old * 1e3:7.0f} ms{new * 1e3:6.0f} ms{old / new:8.1f}")
        print(f"    {'PNG size':30}{sizes[label, 'old'] / 1e3:7.0f} kB{sizes[label, 'new'] / 1e3:6.0f} kB")
    no_plot = best["cli", "--no-plot"]
    print("`cosim run --dt 0.01`, end to end")
    for name in cli:
        extra = "" if name == "--no-plot" else f"  (plot: +{(best['cli', name] - no_plot) * 1e3:.0f} ms)"
        print(f"  {name:30}{best['cli', name] * 1e3:9.0f} ms{extra}")


if __name__ == "__main__":
    main()
