"""``MKRobotPlant``: the simplified MK robot (3)-(4) as an FMI 2.0 co-simulation slave.

The class only declares variables and calls :mod:`mk_model`; its settings are
checked by ``mk_settings.plant_settings_problem``.  Inside one
``do_step`` it integrates with classical RK4 on ``n = ceil(h / h_max)`` equal
internal steps, the wheel torques held (clipped to the actuator limit ``u_max``).

**The bound on h_max.**  A run must end in finite time, so the plant takes at most
:data:`MAX_INTERNAL_STEPS` (10^7, the master's cap on base steps,
``mk_variables.MAX_STEPS``) internal steps for the time it integrates:

* at initialisation, if the host gave a stop time (``setup_experiment``), an
  ``h_max < (stop - start) / 10^7`` is a rejected parameter: the run would take
  more steps than that (the whole run then takes at most 10^7 internal steps
  plus one per communication step, each at least one);
* at every step, one that would need more than 10^7 internal steps fails
  (``fmi2Discard``): the guard for a host that gives no stop time or steps past it.
"""

from __future__ import annotations

import math

from pythonfmu import DefaultExperiment

from . import mk_model
from .fmi_support import MKSlave
from .mk_settings import MAX_INTERNAL_STEPS, plant_settings_problem
from .mk_variables import PLANT

__all__ = ["MAX_INTERNAL_STEPS", "MKRobotPlant"]


class MKRobotPlant(MKSlave):
    """The robot: torques ``u1, u2`` [N·m] in, pose and wheel states out."""

    author = "mk-cosim"
    description = "MK mobile robot, simplified 6-state model (Muszynski & Wronka 2003, eqs. 3-4)"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=32.0, step_size=0.01)

    def _declare(self) -> None:
        self.declare_all(PLANT)
        self._coef = mk_model.coefficients(mk_model.PAPER_ROBOT)
        self._state: tuple[float, ...] = mk_model.initial_state(0.0, 0.0, 0.0, self.R, self.d)
        self._publish()

    def _robot(self) -> mk_model.Robot:
        return mk_model.Robot(**{name: float(getattr(self, name)) for name in mk_model.Robot._fields})

    def _publish(self) -> None:
        self.x, self.y, self.phi1, self.phi2, self.eta1, self.eta2 = self._state
        self.theta = mk_model.theta_of(self.phi1, self.phi2, self._coef.R, self._coef.d)
        self.dphi1 = 2.0 / self._coef.R * self.eta1
        self.dphi2 = 2.0 / self._coef.R * self.eta2

    def _initialize(self) -> None:
        values = self.parameter_values(PLANT)
        if self.refuse(plant_settings_problem(values, self._start_time, self._stop_time)):
            return
        robot = self._robot()
        self._coef = mk_model.coefficients(robot)
        self._state = mk_model.initial_state(self.x0, self.y0, self.theta0, robot.R, robot.d)
        self.effort = 0.0
        self._publish()

    def _step(self, current_time: float, step_size: float) -> bool:
        if not (math.isfinite(step_size) and step_size >= 0.0):
            self.log_error(f"step size h = {step_size!r} s at t = {current_time!r} s: it must be finite and >= 0")
            return False
        ratio = step_size / self.h_max
        if not ratio <= MAX_INTERNAL_STEPS:  # the per-step guard (module docstring)
            self.log_error(
                f"a step of {step_size!r} s needs {ratio:.4g} internal steps of h_max = {self.h_max!r} s; "
                f"at most {MAX_INTERNAL_STEPS:,} are allowed: raise h_max"
            )
            return False
        n = max(1, math.ceil(ratio - 1e-9))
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
        effort = self.effort + (u1 * u1 + u2 * u2) * step_size  # exact: the torques are held over the step
        if not (all(math.isfinite(v) for v in s) and math.isfinite(effort)):
            what = (
                f"state became non-finite: {s!r}" if math.isfinite(effort) else f"effort became non-finite: {effort!r}"
            )
            u = f"({self.u1!r}, {self.u2!r})"
            self.log_error(f"{what} in the step from t = {current_time!r} s (h = {step_size!r} s, u = {u} N.m)")
            return False
        self._state = s
        self.effort = effort
        self._publish()
        return True
