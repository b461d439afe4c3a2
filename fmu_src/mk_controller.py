"""``MKRobotController``: the paper's linearising controller (8)-(10) as a sampled FMU.

At the start of each of its steps (communication point ``t_k``) the controller
samples its inputs and the reference ``zeta_d(t_k)``, computes the torques and
holds them as outputs until its next step: a zero-order hold with no
computation delay.  It carries its own copy of the model parameters, so a user
can give the controller a wrong model of the plant.
"""

from __future__ import annotations

import math
from typing import Any

from pythonfmu import DefaultExperiment

from . import mk_model
from .fmi_support import MKSlave
from .mk_plant import ROBOT_UNITS

__all__ = ["MKRobotController"]

_GAINS = (
    ("e", "m", "distance of the control point from the axle centre, eq. (5)"),
    ("delta", "rad", "angle of the control point, eq. (5)"),
    ("K0_1", "1/s2", "position gain K0 of axis 1, eq. (10)"),
    ("K0_2", "1/s2", "position gain K0 of axis 2, eq. (10)"),
    ("K1_1", "1/s", "velocity gain K1 of axis 1, eq. (10)"),
    ("K1_2", "1/s", "velocity gain K1 of axis 2, eq. (10)"),
)
_INPUTS = (
    ("x", "m", "measured x of the axle centre"),
    ("y", "m", "measured y of the axle centre"),
    ("theta", "rad", "measured heading"),
    ("eta1", "m/s", "measured auxiliary velocity of wheel 1"),
    ("eta2", "m/s", "measured auxiliary velocity of wheel 2"),
)
_OUTPUTS = (
    ("u1", "N.m", "torque command to wheel 1, clipped to +-u_max, held over the step"),
    ("u2", "N.m", "torque command to wheel 2, clipped to +-u_max, held over the step"),
    ("u1_cmd", "N.m", "torque of the control law (8) for wheel 1 before clipping"),
    ("u2_cmd", "N.m", "torque of the control law (8) for wheel 2 before clipping"),
    ("zeta1", "m", "control point (5) from the measurements, axis 1"),
    ("zeta2", "m", "control point (5) from the measurements, axis 2"),
    ("zeta1_d", "m", "reference zeta_d at the sampling instant, axis 1"),
    ("zeta2_d", "m", "reference zeta_d at the sampling instant, axis 2"),
)


class MKRobotController(MKSlave):
    """Sampled controller: measured state in, held torques ``u1, u2`` [N·m] out."""

    author = "mk-cosim"
    description = (
        "Simplified static linearising controller of the MK robot (Muszynski & Wronka 2003, eqs. 8-10)"
    )
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=32.0, step_size=0.01)

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        for name, value in zip(mk_model.Robot._fields, mk_model.PAPER_ROBOT, strict=False):
            unit, text = ROBOT_UNITS[name]
            self.declare(name, value, "parameter", unit, f"controller's model: {text}")
        for (name, unit, text), value in zip(_GAINS, mk_model.PAPER_CONTROLLER, strict=False):
            self.declare(name, value, "parameter", unit, text)
        self.declare("u_max", 1.5, "parameter", "N.m", "torque limit of the commands")
        codes = ", ".join(f"{v} = {k}" for k, v in mk_model.TRAJECTORIES.items())
        self.declare_integer(
            "trajectory", mk_model.TRAJECTORIES["circle"], "parameter", f"reference: {codes}"
        )
        for name, unit, text in _INPUTS:
            self.declare(name, 0.0, "input", unit, text)
        for name, unit, text in _OUTPUTS:
            self.declare(name, 0.0, "discrete_output", unit, text)
        self.declare_integer("n_saturated", 0, "output", "number of samples with a command clipped")
        self._law = self._make_law()

    def _make_law(self) -> mk_model.ControlLaw | None:
        """The control law of the current parameters, or ``None`` after rejecting them."""
        robot = mk_model.Robot(*(float(getattr(self, n)) for n in mk_model.Robot._fields))
        gains = mk_model.Controller(*(float(getattr(self, n)) for n in mk_model.Controller._fields))
        try:
            mk_model.check_robot(robot)
            mk_model.check_controller(gains)
            self._reference = mk_model.trajectory(int(self.trajectory))
        except ValueError as err:
            self.reject(str(err))
            return None
        if not self.u_max > 0.0:
            self.reject(f"u_max = {self.u_max!r} is not allowed: it must be > 0")
            return None
        return mk_model.ControlLaw(mk_model.coefficients(robot), *gains)

    def exit_initialization_mode(self) -> None:
        self._law = self._make_law()
        self.n_saturated = 0

    def do_step(self, current_time: float, step_size: float) -> bool:
        if self._law is None:
            return self.refuse_step(current_time)
        ref = self._reference(current_time)
        try:
            (u1, u2), (self.zeta1, self.zeta2) = mk_model.control(
                self._law, self.x, self.y, self.theta, self.eta1, self.eta2, ref
            )
        except (ValueError, OverflowError, ZeroDivisionError):  # e.g. cos(inf): "math domain error"
            u1 = u2 = math.nan
        if not (math.isfinite(u1) and math.isfinite(u2)):
            self.log_error(f"control law gave non-finite torques ({u1!r}, {u2!r}) at t = {current_time!r} s")
            return False
        self.zeta1_d, self.zeta2_d = ref[0]
        self.u1_cmd, self.u2_cmd = u1, u2
        lim = self.u_max
        self.u1 = min(max(u1, -lim), lim)
        self.u2 = min(max(u2, -lim), lim)
        if self.u1 != u1 or self.u2 != u2:
            self.n_saturated += 1
        return True
