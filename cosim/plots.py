"""``run.png``: the paper's Fig. 4/5 — path with reference, tracking error, torques."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .experiment import RunResult
from .metrics import reference, true_control_point

__all__ = ["plot_run"]


def plot_run(result: RunResult, path: Path) -> None:
    """Save the three panels of a run to ``path`` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sim = result.simulation
    t = sim.column("time")
    e = result.metrics["control_point"]["e"]
    delta = result.metrics["control_point"]["delta"]
    x, y = sim.column("plant.x"), sim.column("plant.y")
    zeta = true_control_point(sim, e, delta)
    ref = reference(t, result.config.trajectory)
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
        f"MK robot, {cfg.trajectory}, dt = {cfg.dt:g} s, {cfg.exchange}"
        + ("" if result.ok else f" — FAILED at t = {t[-1]:g} s")
    )
    fig.savefig(path, dpi=110)
    plt.close(fig)
