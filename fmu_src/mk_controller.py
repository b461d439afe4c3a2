"""``MKRobotController``: the paper's linearising controller (8)-(10) as a sampled FMU.

At the start of each of its steps (communication point ``t_k``) the controller
samples its inputs and the reference ``zeta_d(t_k)``, computes the torques and
holds them as outputs until its next step: a zero-order hold with no
computation delay.  It carries its own copy of the model parameters, so a user
can give the controller a wrong model of the plant.

A host that steps it past a sampling instant (at a step other than ``Ts``, not to its
output ``t_next``) makes it miss that instant: it samples late, at the start of the next
step, counts the instant in its output ``n_missed``, and the first time logs a warning
(category ``sampling``) that says so and what to do (``mk_onboard``'s docstring has the
exact definition).

The class only declares variables and copies values: the settings are checked by
``mk_settings.controller_settings_problem``, and the sampling clock, the feedback,
the law and the counters are ``mk_onboard.Onboard``'s.
"""

from __future__ import annotations

from typing import ClassVar

from pythonfmu import DefaultExperiment, Fmi2Slave
from pythonfmu.enums import Fmi2Status

from .fmi_support import MKSlave, attribute_copier
from .mk_onboard import INITIAL_OUTPUTS, SAMPLE_OUTPUTS, STEP_OUTPUTS, Onboard
from .mk_settings import controller_settings_problem
from .mk_variables import CONTROLLER

__all__ = ["SAMPLING_CATEGORY", "MKRobotController"]

#: The log category of the warning that the host stepped past a sampling instant (``Onboard.missed_warning``).
SAMPLING_CATEGORY = "sampling"

#: pythonfmu's log categories and the controller's own, declared in the model description.
_LOG_CATEGORIES = {
    **Fmi2Slave.log_categories,
    SAMPLING_CATEGORY: "Warning (once) that the host stepped past a sampling instant: see output n_missed.",
}

_copy_all = attribute_copier(INITIAL_OUTPUTS + SAMPLE_OUTPUTS + STEP_OUTPUTS)
_copy_sample = attribute_copier(SAMPLE_OUTPUTS)
_copy_step = attribute_copier(STEP_OUTPUTS)


class MKRobotController(MKSlave):
    """Sampled controller: measured state in, held torques ``u1, u2`` [N·m] out."""

    author = "mk-cosim"
    description = "Simplified static linearising controller of the MK robot (Muszynski & Wronka 2003, eqs. 8-10)"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=32.0, step_size=0.01)
    log_categories: ClassVar[dict[str, str]] = _LOG_CATEGORIES

    def _declare(self) -> None:
        self.declare_all(CONTROLLER)
        self._onboard: Onboard | None = None
        self._initialize()  # the defaults: the outputs set at initialisation (t_next, ops_*, exec_time)

    def _initialize(self) -> None:
        values = self.parameter_values(CONTROLLER)
        if self.refuse(controller_settings_problem(values)):
            self._onboard = None
            return
        self._onboard = Onboard(values)
        _copy_all(self, self._onboard)

    def _step(self, current_time: float, step_size: float) -> bool:
        """One step of the onboard computer (``Onboard.step``), its inputs read from this instance."""
        onboard = self._onboard
        assert onboard is not None  # do_step refuses to step a rejected instance
        samples = onboard.n_samples
        failure = onboard.step(current_time, step_size, self)
        if onboard.n_samples != samples or failure is not None:
            _copy_sample(self, onboard)
        _copy_step(self, onboard)
        if onboard.warning is not None:  # the first sampling instant the host stepped past
            self.log(onboard.warning, Fmi2Status.warning, SAMPLING_CATEGORY)
        if failure is not None:
            self.log_error(failure)
            return False
        return True
