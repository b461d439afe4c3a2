"""``MKRobotPlant``: the simplified MK robot (3)-(4) as an FMI 2.0 co-simulation slave.

The class only declares variables and calls :mod:`mk_model`.  Inside one
``do_step`` it integrates with classical RK4 on ``n = ceil(h / h_max)`` equal
internal steps, the wheel torques held (clipped to the actuator limit ``u_max``).
"""

from __future__ import annotations

import math
from typing import Any

from pythonfmu import DefaultExperiment

from . import mk_model
from .fmi_support import MKSlave

__all__ = ["ROBOT_UNITS", "MKRobotPlant"]

#: Units and descriptions of the model parameters of :class:`mk_model.Robot`.
ROBOT_UNITS: dict[str, tuple[str, str]] = {
    "R": ("m", "wheel radius"),
    "d": ("m", "half the distance between the wheels"),
    "l": ("m", "distance of the body's centre of mass from the axle"),
    "lc": ("m", "half the length of the body cylinder"),
    "rc": ("m", "radius of the body cylinder"),
    "mc": ("kg", "mass of the body"),
    "mo": ("kg", "mass of the axle"),
    "mk": ("kg", "mass of one wheel"),
    "k1": ("kg.m2/s", "friction coefficient at the wheel hubs, eq. (4)"),
    "alpha": ("rad", "body deviation from the vertical, frozen in the simplified model"),
}

_OUTPUTS = (
    ("x", "m", "x of the axle centre, eq. (3)"),
    ("y", "m", "y of the axle centre, eq. (3)"),
    ("theta", "rad", "heading R/(2d)(phi2 - phi1)"),
    ("phi1", "rad", "angle of wheel 1 relative to the body"),
    ("phi2", "rad", "angle of wheel 2 relative to the body"),
    ("eta1", "m/s", "auxiliary velocity of wheel 1, eq. (2)"),
    ("eta2", "m/s", "auxiliary velocity of wheel 2, eq. (2)"),
    ("dphi1", "rad/s", "wheel rate (2/R) eta1"),
    ("dphi2", "rad/s", "wheel rate (2/R) eta2"),
    ("effort", "N2.m2.s", "integral of u1^2 + u2^2 over time, of the torques applied (after the actuator limit)"),
)


_MAX_INTERNAL_STEPS = 1_000_000  # per communication step: a guard against h_max = 1e-300


class MKRobotPlant(MKSlave):
    """The robot: torques ``u1, u2`` [N·m] in, pose and wheel states out."""

    author = "mk-cosim"
    description = "MK mobile robot, simplified 6-state model (Muszynski & Wronka 2003, eqs. 3-4)"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=32.0, step_size=0.01)

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        for name, value in zip(mk_model.Robot._fields, mk_model.PAPER_ROBOT, strict=False):
            unit, text = ROBOT_UNITS[name]
            self.declare(name, value, "parameter", unit, text)
        limit = "actuator torque limit: torques are clipped to [-u_max, u_max]"
        self.declare("u_max", 1.5, "parameter", "N.m", limit)
        self.declare("x0", 0.0, "parameter", "m", "initial x")
        self.declare("y0", 0.0, "parameter", "m", "initial y")
        self.declare("theta0", 0.0, "parameter", "rad", "initial heading (wheels start at -+theta0 d/R)")
        self.declare(
            "h_max",
            0.01,
            "parameter",
            "s",
            "longest internal RK4 step; a communication step is split into ceil(h/h_max) equal steps",
        )
        self.declare("u1", 0.0, "input", "N.m", "torque on wheel 1, relative to the body")
        self.declare("u2", 0.0, "input", "N.m", "torque on wheel 2, relative to the body")
        for name, unit, text in _OUTPUTS:
            self.declare(name, 0.0, "output", unit, text)
        self._coef = mk_model.coefficients(mk_model.PAPER_ROBOT)
        self._state: tuple[float, ...] = mk_model.initial_state(0.0, 0.0, 0.0, self.R, self.d)
        self._publish()

    def _robot(self) -> mk_model.Robot:
        return mk_model.Robot(*(float(getattr(self, name)) for name in mk_model.Robot._fields))

    def _publish(self) -> None:
        self.x, self.y, self.phi1, self.phi2, self.eta1, self.eta2 = self._state
        self.theta = mk_model.theta_of(self.phi1, self.phi2, self._coef.R, self._coef.d)
        self.dphi1 = 2.0 / self._coef.R * self.eta1
        self.dphi2 = 2.0 / self._coef.R * self.eta2

    def _check(self, robot: mk_model.Robot) -> str | None:
        try:
            mk_model.check_robot(robot)
        except ValueError as err:
            return str(err)
        for name in ("u_max", "h_max"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                return f"{name} = {value!r} is not allowed: it must be a finite number > 0"
        for name in ("x0", "y0", "theta0"):
            if not math.isfinite(getattr(self, name)):
                return f"{name} = {getattr(self, name)!r} is not allowed: it must be finite"
        return None

    def exit_initialization_mode(self) -> None:
        robot = self._robot()
        problem = self._check(robot)
        if problem is not None:
            self.reject(problem)
            return
        self._coef = mk_model.coefficients(robot)
        self._state = mk_model.initial_state(self.x0, self.y0, self.theta0, robot.R, robot.d)
        self.effort = 0.0
        self._publish()

    def do_step(self, current_time: float, step_size: float) -> bool:
        if self.rejection is not None:
            return self.refuse_step(current_time)
        n = max(1, math.ceil(step_size / self.h_max - 1e-9))
        if n > _MAX_INTERNAL_STEPS:
            self.log_error(
                f"a step of {step_size!r} s needs {n} internal steps of h_max = {self.h_max!r} s; "
                f"at most {_MAX_INTERNAL_STEPS} are allowed: raise h_max"
            )
            return False
        h = step_size / n
        lim = self.u_max
        u1 = min(max(self.u1, -lim), lim)
        u2 = min(max(self.u2, -lim), lim)
        s = self._state
        coef = self._coef
        try:
            for _ in range(n):
                s = mk_model.rk4_step(mk_model.derivatives, s, u1, u2, coef, h)
        except (ValueError, OverflowError, ZeroDivisionError):  # e.g. cos(inf): "math domain error"
            s = (math.nan,) * len(s)
        if not all(math.isfinite(v) for v in s):
            self.log_error(
                f"state became non-finite in the step from t = {current_time!r} s "
                f"(h = {step_size!r} s, u = ({self.u1!r}, {self.u2!r}) N.m): {s!r}"
            )
            return False
        self._state = s
        self.effort += (u1 * u1 + u2 * u2) * step_size  # exact: the torques are held over the step
        self._publish()
        return True
