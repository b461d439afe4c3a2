"""Independent references for the tests: the same equations without FMI, and a tight integration.

``monolithic`` is the co-simulated system written as one plain Python loop over
the model functions of ``fmu_src.mk_model``: same steps, same exchange order,
no FMUs and no master.  ``tight_reference`` integrates the plant with SciPy's
DOP853 at rtol = 1e-12 between the controller's samples instead of RK4.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp

from fmu_src import mk_model as mk


def _clip(u: float, lim: float) -> float:
    return min(max(u, -lim), lim)


def monolithic(
    dt: float,
    n_steps: int,
    *,
    n_controller: int = 1,
    n_plant: int = 1,
    delay: bool = False,
    robot: mk.Robot = mk.PAPER_ROBOT,
    gains: mk.Controller = mk.PAPER_CONTROLLER,
    u_max: float = 1.5,
    h_max: float = 0.01,
    trajectory: str = "circle",
    controller_robot: mk.Robot | None = None,
) -> dict[str, np.ndarray]:
    """Rows ``t_k = k·dt`` of pose and applied torque.

    The controller samples at every ``n_controller``-th base step and holds its
    torque.  The plant steps at every ``n_plant``-th base step with the torque
    the controller holds, which is, without ``delay``, the one computed at its
    latest sample, and with ``delay`` the one computed a sample earlier (what a
    Jacobi exchange gives).
    """
    coef = mk.coefficients(robot)
    law = mk.ControlLaw(mk.coefficients(controller_robot or robot), **gains._asdict())
    ref = mk.trajectory(mk.TRAJECTORIES[trajectory])
    s = mk.initial_state(0.0, 0.0, 0.0, robot.R, robot.d)
    held = visible = (0.0, 0.0)  # the controller's output, start value 0
    h_plant = n_plant * dt
    n_sub = max(1, math.ceil(h_plant / h_max - 1e-9))
    rows = []
    for k in range(n_steps + 1):
        t = k * dt
        theta = mk.theta_of(s[2], s[3], robot.R, robot.d)
        if k < n_steps and k % n_controller == 0:
            if delay:
                visible = held  # the torque of the previous sample, published at this one
            (u1, u2), _ = mk.control(law, s[0], s[1], theta, s[4], s[5], ref(t))
            held = (_clip(u1, u_max), _clip(u2, u_max))
            if not delay:
                visible = held
        if k < n_steps and k % n_plant == 0:
            applied = visible
        rows.append((t, s[0], s[1], theta, *applied))
        if k < n_steps and k % n_plant == 0:
            u1, u2 = _clip(applied[0], u_max), _clip(applied[1], u_max)
            for _ in range(n_sub):
                s = mk.rk4_step(mk.derivatives, s, u1, u2, coef, h_plant / n_sub)
    a = np.array(rows)
    return {"time": a[:, 0], "x": a[:, 1], "y": a[:, 2], "theta": a[:, 3], "u1": a[:, 4], "u2": a[:, 5]}


def tight_reference(dt: float, n_steps: int, *, u_max: float = 1.5) -> dict[str, np.ndarray]:
    """The sampled closed loop with the plant integrated by DOP853 (rtol 1e-12, atol 1e-13)."""
    robot, coef = mk.PAPER_ROBOT, mk.coefficients(mk.PAPER_ROBOT)
    law = mk.ControlLaw(coef, **mk.PAPER_CONTROLLER._asdict())
    s = np.array(mk.initial_state(0.0, 0.0, 0.0, robot.R, robot.d))
    rows = []
    for k in range(n_steps + 1):
        t = k * dt
        theta = mk.theta_of(s[2], s[3], robot.R, robot.d)
        rows.append((t, s[0], s[1], theta))
        if k == n_steps:
            break
        (u1, u2), _ = mk.control(law, s[0], s[1], theta, s[4], s[5], mk.circle(t))
        u1, u2 = _clip(u1, u_max), _clip(u2, u_max)
        sol = solve_ivp(
            lambda _t, y, u1=u1, u2=u2: mk.derivatives(y, u1, u2, coef),
            (t, t + dt),
            s,
            method="DOP853",
            rtol=1e-12,
            atol=1e-13,
        )
        s = sol.y[:, -1]
    a = np.array(rows)
    return {"time": a[:, 0], "x": a[:, 1], "y": a[:, 2], "theta": a[:, 3]}
