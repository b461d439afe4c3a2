"""``MKRobotPlant``: the MK robot as an FMI 2.0 co-simulation slave, simplified (3)-(4) or full model.

The parameter ``model`` chooses the equations: ``simplified`` (the default), the paper's
6-state model (3)-(4) with the body angle frozen at the parameter ``alpha``
(:mod:`mk_model`), or ``full``, the 8-state model with the body swinging about the axle
under gravity ``g`` and the motors' reaction torques (:mod:`mk_full_model`, from
``alpha0``, ``alpha_dot0``).  The class only declares variables and calls those modules;
its settings are checked by ``mk_settings.plant_settings_problem``.  Inside one
``do_step`` it integrates with classical RK4 on ``n = ceil(h / h_max)`` equal
internal steps, the wheel torques held (clipped to the actuator limit ``u_max``).

**The body angle.**  The outputs ``alpha_body``, ``alpha_dot`` follow the full model's sign:
``alpha > 0`` puts the body's centre behind the axle, the sense in which the paper's
odometry (11) adds ``R·dalpha/dt``.  The paper's N in (4), and so the simplified
model's parameter ``alpha``, has the opposite sense (``mk_full_model``'s docstring):
the simplified plant outputs ``alpha_body = -alpha`` (the parameter), frozen, and
``alpha_dot = 0``.  The full model's body **falls over** when ``|alpha|`` reaches
``mk_settings.ALPHA_LIMIT`` = pi/2 (swung up to the horizontal, it no longer hangs): the
step fails there (``fmi2Discard``, the rows up to the step before are kept).

**Accuracy.**  RK4's error grows with ``h_max`` times the fastest motion: the full model's
body swings freely at ~11 rad/s for the paper's robot, and ``h_max = 0.002`` s keeps
the energy drift below 1e-8 over 10 s (7.6e-6 at the default 0.01); the README gives
the rule, ``tests/test_fmus.py`` the comparison with a tight integration.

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

from . import mk_full_model, mk_model
from .fmi_support import MKSlave
from .mk_settings import ALPHA_LIMIT, MAX_INTERNAL_STEPS, full_robot, plant_settings_problem
from .mk_variables import MODELS, PLANT

__all__ = ["MAX_INTERNAL_STEPS", "MKRobotPlant"]


class MKRobotPlant(MKSlave):
    """The robot: torques ``u1, u2`` [N·m] in, pose and wheel states out."""

    author = "mk-cosim"
    description = (
        "MK mobile robot: the simplified 6-state model (Muszynski & Wronka 2003, eqs. 3-4) "
        "or the full 8-state model with the swinging body (parameter model)"
    )
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=32.0, step_size=0.01)

    def _declare(self) -> None:
        self.declare_all(PLANT)
        self._coef = mk_model.coefficients(mk_model.PAPER_ROBOT)
        self._full: mk_full_model.FullRobot | None = None  # the full model's parameters, if chosen
        self._state: tuple[float, ...] = mk_model.initial_state(0.0, 0.0, 0.0, self.R, self.d)
        self._publish()

    def _robot(self) -> mk_model.Robot:
        return mk_model.Robot(**{name: float(getattr(self, name)) for name in mk_model.Robot._fields})

    def _publish(self) -> None:
        if self._full is None:
            self.x, self.y, self.phi1, self.phi2, self.eta1, self.eta2 = self._state
            self.alpha_body = 0.0 - self.alpha  # the full model's sense (module docstring); +0.0 at alpha = 0
            self.alpha_dot = 0.0
        else:
            self.x, self.y, self.phi1, self.phi2, self.alpha_body, self.eta1, self.eta2, eta3 = self._state
            self.alpha_dot = eta3 / self._full.R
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
        self._full = None
        if self.model == MODELS["full"]:
            self._full = full_robot(values)
            x, y, phi1, phi2, eta1, eta2 = self._state
            self._state = (x, y, phi1, phi2, float(self.alpha0), eta1, eta2, robot.R * self.alpha_dot0)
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
        full = self._full
        try:
            if full is None:
                coef = self._coef
                for _ in range(n):
                    s = mk_model.rk4_step(mk_model.derivatives, s, u1, u2, coef, h)
            else:
                for k in range(n):
                    s = mk_model.rk4_step(mk_full_model.derivatives, s, u1, u2, full, h)  # type: ignore[arg-type]
                    if not abs(s[4]) < ALPHA_LIMIT and math.isfinite(s[4]):
                        self.log_error(
                            f"the body fell over: |alpha| = {abs(s[4]):.4g} rad reached pi/2 (swung up to the "
                            f"horizontal) by t = {current_time + (k + 1) * h:.6g} s"
                        )
                        return False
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
