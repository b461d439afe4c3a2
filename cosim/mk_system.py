"""The MK system: the robot plant and its sampled controller, as data — the one place that names them.

Components and their FMUs (variables from ``fmu_src.mk_variables``), the
connections (true-state feedback and odometry inputs to the controller, torques
back), the Gauss–Seidel order (controller first: its torque from the samples at
t_k acts on the plant over [t_k, t_k + Ts), no hidden delay), the rule that the
controller's ``Ts`` is its communication step, the default stop time (the
paper's duration of the trajectory), the rules across settings and the metrics.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from fmu_src import mk_model, mk_variables

from .errors import ConfigError
from .master import Connection, SimulationResult
from .metrics import number, rms, rms_integral
from .system import Component, Rules, StepParameter, System, Values

__all__ = [
    "CONTROLLER",
    "FEEDBACK_SIGNALS",
    "MK",
    "PLANT",
    "TORQUES",
    "reference",
    "run_metrics",
    "tracking_error",
    "trajectory_name",
    "true_control_point",
]

PLANT = Component("plant", "MKRobotPlant", "mk_plant", mk_variables.PLANT)
CONTROLLER = Component("controller", "MKRobotController", "mk_controller", mk_variables.CONTROLLER)

#: What the plant feeds the controller: its true pose and wheel velocities (``feedback = ideal``)
#: and the wheel angles its encoders read (``feedback = odometry``).  A host that leaves
#: ``phi1``/``phi2`` unconnected runs odometry on wheels that never turn.
FEEDBACK_SIGNALS = ("x", "y", "theta", "eta1", "eta2", "phi1", "phi2")
#: What the controller feeds the plant.
TORQUES = ("u1", "u2")


def trajectory_name(values: Values) -> str:
    """The name of the controller's reference trajectory in resolved parameter ``values``."""
    code = values["controller"]["trajectory"]
    return next(name for name, c in mk_model.TRAJECTORIES.items() if c == code)


def _stop_time(values: Values) -> float:
    return mk_model.TRAJECTORY_STOP_TIMES[trajectory_name(values)]


def _check(config: Any) -> None:
    """Settings the MK system cannot run together (each FMU checks its own parameters too)."""
    given = config.parameters.get("controller", {})
    code = given.get("trajectory", mk_model.TRAJECTORIES["circle"])
    if code not in mk_model.TRAJECTORIES.values():
        raise ConfigError(
            f"controller.trajectory = {code!r} is not a known trajectory code; choose one of: "
            + ", ".join(f"{v} ({k})" for k, v in mk_model.TRAJECTORIES.items()),
            instance="controller",
            parameter="trajectory",
            value=code,
            reason="not a known trajectory code",
        )
    delay = given.get("delay", 0.0)
    if config.exchange == "jacobi" and delay != 0.0:
        reason = (
            "a Jacobi exchange already delays the torque by a whole controller step; model a delay with gauss-seidel"
        )
        raise ConfigError(
            f"controller.delay = {delay!r} is not allowed with exchange = 'jacobi': {reason}",
            instance="controller",
            parameter="delay",
            value=delay,
            reason=reason,
        )


def reference(times: np.ndarray, trajectory: str) -> np.ndarray:
    """The reference ``zeta_d(t)`` [m] of (12)/(13) at ``times``, shape ``(n, 2)``."""
    f = mk_model.trajectory(mk_model.TRAJECTORIES[trajectory])
    return np.array([f(float(t))[0] for t in times]).reshape(-1, 2)


def true_control_point(sim: SimulationResult, e: float, delta: float) -> np.ndarray:
    """The control point (5) [m] of the plant's true pose at every row, shape ``(n, 2)``."""
    x, y, theta = sim.column("plant.x"), sim.column("plant.y"), sim.column("plant.theta")
    return np.column_stack((x + e * np.cos(theta + delta), y + e * np.sin(theta + delta)))


def tracking_error(sim: SimulationResult, trajectory: str, e: float, delta: float) -> np.ndarray:
    """``|zeta - zeta_d|`` [m] of the plant's true control point (5) at every row."""
    zeta = true_control_point(sim, e, delta)
    return np.hypot(*(zeta - reference(sim.column("time"), trajectory)).T)


def run_metrics(sim: SimulationResult, values: Values) -> dict[str, Any]:
    """The metrics of ``metrics.json`` for a run with resolved parameter ``values``.

    ``error_*`` [m] are of the true control point (5) — ``e``, ``delta`` as the
    controller was given them — against the reference over all rows;
    ``saturation_fraction`` is the share of controller samples with a clipped
    command; ``effort`` [N²·m²·s] is ``∫(u1² + u2²)dt`` of the torques the plant
    applied, after its actuator limit (its output ``effort``).
    """
    e, delta = float(values["controller"]["e"]), float(values["controller"]["delta"])
    with np.errstate(over="ignore", invalid="ignore"):  # a failed run may hold huge values
        return _metrics(sim, trajectory_name(values), e, delta)


def _metrics(sim: SimulationResult, trajectory: str, e: float, delta: float) -> dict[str, Any]:
    err = tracking_error(sim, trajectory, e, delta)
    samples = sim.integers.get("controller.n_samples", 0)
    saturated = sim.integers.get("controller.n_saturated")
    finite = err[np.isfinite(err)]

    times = sim.column("time")
    return {
        "status": sim.status,
        "message": sim.message,
        "final_time": float(sim.data[-1, 0]),
        "rows": len(sim.data),
        "grid_step": float(times[1] - times[0]) if len(times) > 1 else None,  # the rows' spacing: dt
        "error_rms": number(rms(finite)) if finite.size else None,
        "error_rms_integral": number(rms_integral(times, err)),
        "error_max": number(float(np.max(finite))) if finite.size else None,
        "error_final": number(float(err[-1])),
        "saturation_fraction": (saturated / samples) if samples and saturated is not None else None,
        "saturated_samples": saturated,
        "controller_samples": samples,
        "communication_steps": dict(sim.n_instance_steps),  # per instance; the plant's count shows its cuts
        "effort": number(float(sim.column("plant.effort")[-1])),
        "control_point": {"e": e, "delta": delta},
        **_onboard(sim),
    }


def _onboard(sim: SimulationResult) -> dict[str, Any]:
    """What the controller reports of its sensors and arithmetic (final values of its outputs)."""
    if "controller.pose_error" not in sim.columns:
        return {}
    last = {
        name: float(sim.column(f"controller.{name}")[-1])
        for name in ("pose_error_max", "heading_error_max", "velocity_error_max", "exec_time")
    }
    pose, velocity = sim.column("controller.pose_error"), sim.column("controller.velocity_error")
    return {
        "odometry_pose_error_max": number(last["pose_error_max"]),
        "odometry_pose_error_rms": number(rms(pose)),
        "odometry_heading_error_max": number(last["heading_error_max"]),
        "velocity_estimate_error_max": number(last["velocity_error_max"]),
        "velocity_estimate_error_rms": number(rms(velocity)),
        "overflowed_samples": sim.integers.get("controller.n_overflow"),
        "operations_per_step": {op: sim.integers.get(f"controller.ops_{op}") for op in ("add", "mul", "trig")},
        "execution_time_estimate": number(last["exec_time"]),
    }


def _summary(values: Values) -> dict[str, Any]:
    return {"trajectory": trajectory_name(values)}


MK = System(
    name="MK",
    description="MK mobile robot (simplified model (3)-(4)) with its sampled linearising controller (8)-(10)",
    components=(PLANT, CONTROLLER),
    connections=(
        *(Connection(f"plant.{v}", f"controller.{v}") for v in FEEDBACK_SIGNALS),
        *(Connection(f"controller.{u}", f"plant.{u}") for u in TORQUES),
    ),
    order=("controller", "plant"),
    step_parameters=(StepParameter("controller", "Ts"),),
    rules=Rules(stop_time=_stop_time, check=_check, metrics=run_metrics, summary=_summary),
)
