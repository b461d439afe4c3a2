"""The MK system: the robot plant and its sampled controller, as data — the one place that names them.

Components and their FMUs (variables from ``fmu_src.mk_variables``), the
connections (true-state feedback and odometry inputs to the controller, torques
back), the Gauss–Seidel order (controller first: its torque from the samples at
t_k acts on the plant over [t_k, t_k + Ts), no hidden delay), the rule that the
controller's ``Ts`` is its communication step, the default stop time (the
paper's duration of the trajectory), the rules across settings and the metrics.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from fmu_src import mk_model, mk_variables

from .errors import ConfigError
from .system import Component, Connection, Rules, StepParameter, System, Values

if TYPE_CHECKING:
    from .master import SimulationResult

__all__ = [
    "CONTROLLER",
    "FEEDBACK_SIGNALS",
    "MK",
    "PLANT",
    "TORQUES",
    "run_metrics",
    "trajectory_name",
]

PLANT = Component("plant", "MKRobotPlant", "mk_plant", mk_variables.PLANT)
CONTROLLER = Component("controller", "MKRobotController", "mk_controller", mk_variables.CONTROLLER)

#: What the plant feeds the controller: its true pose and wheel velocities (``feedback = ideal``),
#: the wheel angles its encoders read and the body rate of the odometry (11) (``feedback = odometry``;
#: the simplified plant's ``alpha_dot`` is 0).  A host that leaves
#: ``phi1``/``phi2`` unconnected runs odometry on wheels that never turn.
FEEDBACK_SIGNALS = ("x", "y", "theta", "eta1", "eta2", "phi1", "phi2", "alpha_dot")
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


def check_fmu_settings(config: Any) -> None:
    """A ConfigError for what the MK FMUs would refuse in ``config``, worded as ``cosim run`` says it.

    ``cosim run`` learns it from the FMUs as it initialises them (``experiment._initialize``:
    ``instance.<the FMU's line>``); what instantiates nothing (``cosim export``, ``cosim predict``)
    asks the FMUs' own checks, ``fmu_src.mk_settings``, which the FMUs call.
    """
    from fmu_src import mk_settings

    values = config.values()
    found = {
        "plant": mk_settings.plant_settings_problem(values["plant"], 0.0, config.resolved_stop_time),
        "controller": mk_settings.controller_settings_problem(values["controller"]),
    }
    for instance, rejection in found.items():
        if rejection is not None:
            value = None if rejection.parameter is None else values[instance][rejection.parameter]
            _head, sep, why = rejection.message.partition(" is not allowed: ")
            raise ConfigError(
                f"{instance}.{rejection.message}",
                instance=instance,
                parameter=rejection.parameter,
                value=value,
                reason=why if sep else rejection.message,
            )


def run_metrics(sim: SimulationResult, values: Values) -> dict[str, Any]:
    """The metrics of ``metrics.json`` (:func:`cosim.mk_metrics.run_metrics`; numpy loads on first use)."""
    from .mk_metrics import run_metrics as metrics

    return metrics(sim, values)


def _summary(values: Values) -> dict[str, Any]:
    return {"trajectory": trajectory_name(values)}


MK = System(
    name="MK",
    description="MK mobile robot (simplified (3)-(4) or full model) with its sampled linearising controller (8)-(10)",
    components=(PLANT, CONTROLLER),
    connections=(
        *(Connection(f"plant.{v}", f"controller.{v}") for v in FEEDBACK_SIGNALS),
        *(Connection(f"controller.{u}", f"plant.{u}") for u in TORQUES),
    ),
    order=("controller", "plant"),
    step_parameters=(StepParameter("controller", "Ts"),),
    rules=Rules(stop_time=_stop_time, check=_check, metrics=run_metrics, summary=_summary),
)
