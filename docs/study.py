"""Tracking error against sample period, encoder resolution and computation delay.

    python docs/study.py            # writes docs/study.png and docs/study.md (about 20 s)

Every run has the paper's robot and gains, the controller sampling at Ts (base
step dt = Ts).  The figure of merit is the RMS of |zeta - zeta_d| of the true
control point after the start-up transient (whose tail, e^(-2.5 t) from 0.9 m,
is below 1e-10 m by 10 s) and before the reference stops.  Sweep 1, the circle
(12) over 10 s <= t < 24 s: odometry feedback (formula (11), backward-difference
wheel rates unless the row says otherwise) with ideal and quantised encoders.  Sweep 2, the Lissajous figure
(13) over 10 s <= t < 192 s: true-state feedback with a computation delay
tau = fraction * Ts.  (On the circle the steady torques are constant, and a
zero-order hold or a delay of a constant changes almost nothing: measured, the
true-state error there stays below 3e-10 m for Ts up to 40 ms and tau up to Ts.)
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from cosim.build import ensure_fmus
from cosim.config import RunConfig
from cosim.experiment import RunResult, run
from cosim.mk_metrics import tracking_error

HERE = Path(__file__).resolve().parent
PERIODS = (0.002, 0.005, 0.01, 0.02, 0.04)
#: (label, controller settings) of the encoder sweep; odometry feedback in all
ENCODERS = (
    ("ideal encoder", {"encoder_counts": 0}),
    ("4096 counts/rev", {"encoder_counts": 4096}),
    ("1024 counts/rev", {"encoder_counts": 1024}),
    ("1024 counts/rev, least-squares rate", {"encoder_counts": 1024, "velocity_estimator": 1}),
    ("256 counts/rev", {"encoder_counts": 256}),
)
DELAYS = (0.0, 0.25, 0.5, 0.75, 1.0)  # fraction of Ts
DELAY_PERIODS = (0.01, 0.04)


def tracking_rms(result: RunResult, trajectory: str, until: float) -> float:
    """RMS tracking error [m] over 10 s <= t < ``until``, or nan for a failed run."""
    if not result.ok:
        return float("nan")
    sim = result.simulation
    t = sim.column("time")
    err = tracking_error(sim, trajectory, 0.1, 0.0)
    window = (t >= 10.0) & (t < until)
    return float(np.sqrt(np.mean(err[window] ** 2)))


def sweep(
    periods: tuple[float, ...] = PERIODS,
    encoders: tuple[tuple[str, dict[str, int]], ...] = ENCODERS,
    delay_periods: tuple[float, ...] = DELAY_PERIODS,
    delays: tuple[float, ...] = DELAYS,
) -> tuple[np.ndarray, np.ndarray]:
    """The two tables of tracking errors [m]: encoders x periods, and delay periods x delay fractions."""
    fmus = ensure_fmus()
    by_encoder = np.empty((len(encoders), len(periods)))
    for i, (_, settings) in enumerate(encoders):
        for j, ts in enumerate(periods):
            cfg = RunConfig(dt=ts, parameters={"controller": {"feedback": 1, **settings}})
            by_encoder[i, j] = tracking_rms(run(cfg, fmus), "circle", 24.0)
    by_delay = np.empty((len(delay_periods), len(delays)))
    for i, ts in enumerate(delay_periods):
        for j, fraction in enumerate(delays):
            cfg = RunConfig(dt=ts, parameters={"controller": {"delay": fraction * ts, "trajectory": 2}})
            by_delay[i, j] = tracking_rms(run(cfg, fmus), "lissajous", 192.0)
    return by_encoder, by_delay


def figure(
    by_encoder: np.ndarray,
    by_delay: np.ndarray,
    path: Path,
    periods: tuple[float, ...] = PERIODS,
    encoders: tuple[tuple[str, dict[str, int]], ...] = ENCODERS,
    delay_periods: tuple[float, ...] = DELAY_PERIODS,
    delays: tuple[float, ...] = DELAYS,
) -> None:
    """The two panels of ``study.png`` for the tables of :func:`sweep` and its axes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.2), layout="constrained")
    for i, (label, settings) in enumerate(encoders):
        style = "s--" if settings.get("velocity_estimator") else "o-"
        a.loglog(np.array(periods) * 1e3, by_encoder[i], style, label=label)
    a.set(
        xlabel="sample period Ts [ms]",
        ylabel="RMS tracking error, 10-24 s [m]",
        title="circle, odometry feedback",
    )
    a.set_xticks(np.array(periods) * 1e3, [f"{ts * 1e3:g}" for ts in periods])
    a.minorticks_off()
    a.legend(fontsize=8)
    for i, ts in enumerate(delay_periods):
        b.plot(delays, by_delay[i], "o-", label=f"Ts = {ts * 1e3:g} ms")
    b.set(
        xlabel="computation delay tau / Ts",
        ylabel="RMS tracking error, 10-192 s [m]",
        title="Lissajous, true-state feedback, delayed torque",
        yscale="log",
    )
    b.legend(fontsize=8)
    for ax in (a, b):
        ax.grid(True, which="both", lw=0.3)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def table(by_encoder: np.ndarray, by_delay: np.ndarray) -> str:
    """The two Markdown tables of the full sweep."""
    lines = [
        "| encoder \\ Ts | " + " | ".join(f"{ts * 1e3:g} ms" for ts in PERIODS) + " |",
        "| --- |" + " --- |" * len(PERIODS),
    ]
    for i, (name, _) in enumerate(ENCODERS):
        lines.append(f"| {name} | " + " | ".join(f"{v:.3g}" for v in by_encoder[i]) + " |")
    lines += ["", "| Ts \\ tau/Ts | " + " | ".join(f"{f:g}" for f in DELAYS) + " |", "| --- |" + " --- |" * len(DELAYS)]
    for i, ts in enumerate(DELAY_PERIODS):
        lines.append(f"| {ts * 1e3:g} ms | " + " | ".join(f"{v:.3g}" for v in by_delay[i]) + " |")
    return "\n".join(lines)


TEXT = """# What a finite sample rate, quantised encoders and a delay do to the paper's controller

Regenerate with `python docs/study.py` (this file and `study.png`). {doc}

![study](study.png)

RMS tracking error [m] of the true control point: circle, 10 s <= t < 24 s, odometry feedback
(first table); Lissajous, 10 s <= t < 192 s, true-state feedback with a delay (second table):

{table}

What it shows (the numbers are deterministic: a rerun gives the same table):

- **Ideal encoders, circle**: the error is the odometry's own pose error, about second order in Ts
  (3.3-3.8x per doubling of Ts from 10 ms up, 6x from 2 to 5 ms). The sampling itself costs almost
  nothing here in steady state: on the circle the torques settle to constants, which a zero-order hold
  reproduces.
- **Quantised encoders**: below some period the error grows as the controller samples *faster*. The
  backward-difference wheel rate divides one encoder count by Ts, so its noise grows like 1/Ts and
  reaches the torques through the gain K1. With 4096 counts/rev the best period is near 5 ms and 2 ms is
  about 15x worse; with 1024 counts/rev the error still falls at 40 ms; with 256 counts/rev the robot loses
  the circle (errors near 1 m) at 2 and 5 ms. A windowed least-squares rate over 4 samples
  (`--set controller.velocity_estimator=least_squares`) averages that noise: with 1024 counts/rev it
  cuts the error fivefold at 2 ms and eightfold at 5 ms, and keeps it between 0.46 and 1.05 mm from 5 to
  40 ms, where the backward difference ranges from 0.64 to 6.8 mm.
- **Computation delay, Lissajous**: the error grows about linearly with tau and roughly triples from
  tau = 0 to tau = Ts (which is exactly the Jacobi exchange); at tau = 0 it grows about in proportion to
  Ts, the first-order error of the zero-order hold.
"""


def main(argv: list[str] | None = None) -> int:
    import argparse

    argparse.ArgumentParser(description=__doc__.splitlines()[0]).parse_args(argv)  # --help, nothing else
    by_encoder, by_delay = sweep()
    figure(by_encoder, by_delay, HERE / "study.png")
    tables = table(by_encoder, by_delay)
    (HERE / "study.md").write_text(TEXT.format(doc=__doc__.split("\n\n", 2)[2].strip(), table=tables))
    print(tables)
    return 0


if __name__ == "__main__":
    sys.exit(main())
