"""Speed of the co-simulation against the same equations in a plain Python loop, in one run.

    python benchmarks/bench_run.py [--repeat N]

Prints, side by side: the wall time of the co-simulated 32 s circle at dt = 0.01
(``cosim.experiment.run``: load both FMUs, initialise, 3200 communication steps,
metrics), the same sampled loop with no FMI (``tests/reference.py``'s
``monolithic``: same model functions, same steps), their ratio, and the end-to-end
time of ``cosim run --dt 0.01 --no-plot`` in a fresh interpreter.  Best of
``--repeat`` interleaved runs each; the machine is noisy, the minimum is the stablest figure.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from reference import monolithic

from cosim.build import ensure_fmus
from cosim.config import RunConfig
from cosim.experiment import run


def timed(f) -> float:
    t0 = time.perf_counter()
    f()
    return time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=9)
    args = parser.parse_args()
    fmus = ensure_fmus()
    config, one_step = RunConfig(dt=0.01), RunConfig(dt=0.01, stop_time=0.01)
    run(config, fmus)  # warm up: imports, page cache

    def cli() -> None:
        with tempfile.TemporaryDirectory() as tmp:
            subprocess.run(
                [
                    sys.executable,
                    "-m",
                    "cosim.cli",
                    "run",
                    "--dt",
                    "0.01",
                    "--no-plot",
                    "--out",
                    str(Path(tmp) / "r"),
                ],
                check=True,
                capture_output=True,
            )

    # interleaved, so that a slow spell of the machine hits all of them alike; minimum of each
    times: dict[str, list[float]] = {"cosim": [], "plain": [], "setup": [], "cli": []}
    for _ in range(args.repeat):
        times["cosim"].append(timed(lambda: run(config, fmus)))
        times["plain"].append(timed(lambda: monolithic(dt=0.01, n_steps=3200)))
        times["setup"].append(timed(lambda: run(one_step, fmus)))
        times["cli"].append(timed(cli))
    cosim, plain, setup, cli_time = (min(times[k]) for k in ("cosim", "plain", "setup", "cli"))
    per_step = (cosim - setup - plain) / 3200
    print(f"32 s circle, dt = 0.01 s (3200 steps), minimum of {args.repeat} interleaved runs")
    print(f"  co-simulation (2 FMUs, fmpy master)   {cosim * 1e3:8.1f} ms")
    print(f"  plain Python loop, no FMI             {plain * 1e3:8.1f} ms")
    print(f"  ratio co-simulation / plain           {cosim / plain:8.2f}")
    print(f"    of which load + initialise + free   {setup * 1e3:8.1f} ms (a 1-step run)")
    print(f"    and FMI exchange per base step      {per_step * 1e6:8.1f} us (2 FMUs: 6 calls)")
    print(f"  `cosim run --dt 0.01 --no-plot`       {cli_time * 1e3:8.1f} ms end to end")


if __name__ == "__main__":
    main()
