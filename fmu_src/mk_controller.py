"""``MKRobotController``: the paper's linearising controller (8)-(10) as a sampled FMU.

At the start of each of its steps (communication point ``t_k``) the controller
samples its inputs and the reference ``zeta_d(t_k)``, computes the torques and
holds them as outputs until its next step: a zero-order hold with no
computation delay.  It carries its own copy of the model parameters, so a user
can give the controller a wrong model of the plant.
"""

from __future__ import annotations

import math
import random
import sys
from collections import deque

from pythonfmu import DefaultExperiment

from . import mk_arith, mk_model, mk_sensors
from .fmi_support import MKSlave
from .mk_variables import CONTROLLER, by_name

__all__ = ["MKRobotController"]

JITTER_DISTRIBUTIONS = mk_sensors.JITTER_DISTRIBUTIONS


class MKRobotController(MKSlave):
    """Sampled controller: measured state in, held torques ``u1, u2`` [N·m] out."""

    author = "mk-cosim"
    description = "Simplified static linearising controller of the MK robot (Muszynski & Wronka 2003, eqs. 8-10)"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=32.0, step_size=0.01)

    def _declare(self) -> None:
        self.declare_all(CONTROLLER)
        self._law = self._make_law()
        self._start()

    def _make_law(self) -> mk_model.ControlLaw | None:
        """The control law of the current parameters, or ``None`` after rejecting them.

        Also its reciprocals, operation counts and execution-time estimate, each checked finite.
        """
        robot = mk_model.Robot(**{n: float(getattr(self, n)) for n in mk_model.Robot._fields})
        gains = mk_model.Controller(**{n: float(getattr(self, n)) for n in mk_model.Controller._fields})
        try:
            problem = self.limits_problem(CONTROLLER)  # every parameter within its declared limits
            if problem is not None:
                raise ValueError(problem)
            mk_model.check_controller(gains)
            self._reference = mk_model.trajectory(int(self.trajectory))
            self._check_settings()
            single = self.arithmetic == mk_arith.ARITHMETIC["float32"]
            mk_model.check_model(robot, gains, mk_model.FLOAT32_MAX if single else math.inf)
            law = mk_model.ControlLaw(m=mk_model.coefficients(robot), **gains._asdict())
            self._inverses = mk_arith.reciprocals(law)  # finite: check_model checked 1/d, e/d, 1/det H, 1/g_b
            # the law is straight-line code: the same operations at every sample
            counter = mk_arith.Float64()
            mk_arith.control_in(counter, law, self._inverses, 0.0, 0.0, 0.0, 0.0, 0.0, mk_model.circle(0.0))
            self.ops_add, self.ops_mul, self.ops_trig = counter.adds, counter.muls, counter.trigs
            self.exec_time = self._execution_time(counter)
        except ValueError as err:
            self.reject(str(err))
            return None
        return law

    def _execution_time(self, counter: mk_arith.Float64) -> float:
        """The execution-time estimate [s]; ``ValueError`` if ``clock_hz`` makes it overflow."""
        cycles = counter.adds * self.cycles_add + counter.muls * self.cycles_mul + counter.trigs * self.cycles_trig
        estimate = mk_arith.execution_time(counter, self.clock_hz, self.cycles_add, self.cycles_mul, self.cycles_trig)
        if math.isfinite(estimate):
            return estimate
        least = cycles / sys.float_info.max
        if not math.isfinite(cycles / least):
            least = math.nextafter(least, math.inf)
        raise ValueError(
            f"clock_hz = {self.clock_hz!r} is not allowed: the execution-time estimate {cycles} cycles / clock_hz "
            f"= {estimate!r} s must be finite; clock_hz must be at least {least!r}"
        )

    def _check_settings(self) -> None:
        if not 0.0 <= self.delay <= self.Ts:
            raise ValueError(f"delay = {self.delay!r} is not allowed: it must lie in [0, Ts] = [0, {self.Ts!r}] s")
        if not 0.0 <= self.jitter < self.Ts:
            raise ValueError(f"jitter = {self.jitter!r} is not allowed: it must lie in [0, Ts) = [0, {self.Ts!r}) s")
        if not (self.dac_bits == 0 or 2 <= self.dac_bits <= 32):
            raise ValueError(f"dac_bits = {self.dac_bits!r} is not allowed: it must be 0 (ideal) or lie in 2..32")
        if self.dac_bits and not self.u_max / (2 ** (self.dac_bits - 1) - 1) > 0.0:
            # u/LSB is computed at every sample: the LSB must not underflow to 0.  The smallest u_max
            # with u_max/(2^(bits-1) - 1) > 0 is 2^(bits-2) subnormal units (the quotient then exceeds half of one).
            least = math.ldexp(1.0, self.dac_bits - 2 - 1074)
            raise ValueError(
                f"u_max = {self.u_max!r} is not allowed with dac_bits = {self.dac_bits}: the DAC step "
                f"LSB = u_max/(2^{self.dac_bits - 1} - 1) underflows to 0; u_max must be at least {least!r}"
            )
        default_fraction = by_name(CONTROLLER)["fraction_length"].start
        if self.fraction_length == default_fraction and self.fraction_length > self.word_length - 3:
            raise ValueError(  # the word set too short for the default fraction: name the word
                f"word_length = {self.word_length!r} is not allowed with fraction_length = {self.fraction_length!r}: "
                f"it must be at least fraction_length + 3 = {self.fraction_length + 3} (a sign bit and two integer "
                "bits, so that pi fits)"
            )
        if not 0 <= self.fraction_length <= self.word_length - 3:
            raise ValueError(
                f"fraction_length = {self.fraction_length!r} is not allowed: it must lie in 0..word_length-3 "
                f"(= {self.word_length - 3}: a sign bit and two integer bits, so that pi fits)"
            )

    def _start(self) -> None:
        """Reset the sampling schedule and the estimators for a run starting at t = 0."""
        self.n_saturated = self.n_samples = 0
        self.pose_error_max = self.velocity_error_max = self.heading_error_max = 0.0
        self._rng = random.Random(self.seed)
        self._times: list[float] = []  # the sampling instants drawn so far
        self._k = 0  # index of the next sample
        self._next_sample = self._sample_time(0)
        self._pending: deque[tuple[float, float, float]] = deque()  # (release time, u1, u2)
        self._odometry: mk_sensors.OdometryState | None = None
        self._history: deque[tuple[float, float, float]] = deque(maxlen=max(2, self.velocity_window))
        self._tol = 1e-9 * self.Ts
        self.t_next = self._next_event_after(0.0)
        self.n_overflow = 0
        kind = self.arithmetic
        if kind == mk_arith.ARITHMETIC["fixed"]:
            self._arith: mk_arith.Float64 = mk_arith.Fixed(self.word_length, self.fraction_length)
        elif kind == mk_arith.ARITHMETIC["float32"]:
            self._arith = mk_arith.Float32()
        else:
            self._arith = mk_arith.Float64()

    def _initialize(self) -> None:
        self._law = self._make_law()
        if self._law is not None:
            self._start()

    def _sample_time(self, k: int) -> float:
        """t_k = k*Ts + j_k, with j_k drawn in order from the seeded sequence (j = 0 without jitter)."""
        while len(self._times) <= k:
            n = len(self._times)
            if self.jitter == 0.0:
                j = 0.0
            elif self.jitter_distribution == JITTER_DISTRIBUTIONS["uniform"]:
                j = self._rng.random() * self.jitter
            else:  # half-normal with sigma = J/3, kept below J
                j = min(abs(self._rng.gauss(0.0, self.jitter / 3.0)), math.nextafter(self.jitter, 0.0))
            self._times.append(n * self.Ts + j)
        return self._times[k]

    def _next_event_after(self, end: float) -> float:
        """The first sampling or release instant after ``end`` [s], counting the events due at ``end``."""
        tol = self._tol
        if not self._pending and self.delay <= tol:  # periodic or jittered sampling only
            return self._next_sample if self._next_sample > end + tol else self._sample_time(self._k + 1)
        candidates = [t for t, _, _ in self._pending if t > end + tol]
        if self._next_sample > end + tol:
            candidates.append(self._next_sample)
        else:  # sampled at the start of the next step: then its release, and the sample after it
            if self.delay > tol:
                candidates.append(end + self.delay)
            candidates.append(self._sample_time(self._k + 1))
        return min(candidates)

    def _feedback(self, t: float) -> tuple[float, float, float, float, float]:
        """(x, y, theta, eta1, eta2) the control law uses at the sample at ``t``."""
        if self.feedback == mk_sensors.FEEDBACK["ideal"]:
            return self.x, self.y, self.theta, self.eta1, self.eta2
        m = self._law.m  # type: ignore[union-attr]
        phi1 = mk_sensors.encoder_angle(self.phi1, self.encoder_counts)
        phi2 = mk_sensors.encoder_angle(self.phi2, self.encoder_counts)
        if self._odometry is None:
            self._phi0 = (phi1, phi2)
            self._odometry = mk_sensors.odometry_start(self.x0, self.y0, self.theta0, phi1, phi2)
        else:
            self._odometry = mk_sensors.odometry_update(self._odometry, phi1, phi2, m.R, m.d, self.theta0, self._phi0)
        self._history.append((t, phi1, phi2))
        times = [h[0] for h in self._history]
        w1 = mk_sensors.wheel_rate(times, [h[1] for h in self._history], self.velocity_estimator)
        w2 = mk_sensors.wheel_rate(times, [h[2] for h in self._history], self.velocity_estimator)
        o = self._odometry
        return o.x, o.y, o.theta, 0.5 * m.R * w1, 0.5 * m.R * w2

    def _sample(self, t: float) -> bool:
        """Sample at ``t``: feedback, reference, control law, limits; False if non-finite."""
        try:
            law = self._law
            assert law is not None  # do_step refuses to step without one
            fb = self._feedback(t)
            ref = self._reference(t)
            if self.arithmetic == mk_arith.ARITHMETIC["float64"]:
                (u1, u2), (zeta1, zeta2) = mk_model.control(law, *fb, ref)
            else:
                self._arith.reset()
                (u1, u2), (zeta1, zeta2) = mk_arith.control_in(self._arith, law, self._inverses, *fb, ref)
                if self._arith.overflows:
                    self.n_overflow += 1
        except (ValueError, OverflowError, ZeroDivisionError):  # e.g. cos(inf): "math domain error"
            u1 = u2 = math.nan
        if not (math.isfinite(u1) and math.isfinite(u2)):
            self.log_error(f"control law gave non-finite torques ({u1!r}, {u2!r}) at t = {t!r} s")
            return False
        self.x_hat, self.y_hat, self.theta_hat, self.eta1_hat, self.eta2_hat = fb
        self.zeta1, self.zeta2 = zeta1, zeta2
        self.zeta1_d, self.zeta2_d = ref[0]
        self.u1_cmd, self.u2_cmd = u1, u2
        lim = self.u_max
        if abs(u1) > lim or abs(u2) > lim:
            self.n_saturated += 1
        self.n_samples += 1
        if self.feedback != mk_sensors.FEEDBACK["ideal"]:  # ideal feedback: both errors stay 0
            self.pose_error = math.hypot(fb[0] - self.x, fb[1] - self.y)
            self.velocity_error = max(abs(fb[3] - self.eta1), abs(fb[4] - self.eta2))
            self.pose_error_max = max(self.pose_error_max, self.pose_error)
            self.heading_error = abs(fb[2] - self.theta)
            self.heading_error_max = max(self.heading_error_max, self.heading_error)
            self.velocity_error_max = max(self.velocity_error_max, self.velocity_error)
        if self.dac_bits:
            command = (mk_sensors.dac(u1, lim, self.dac_bits), mk_sensors.dac(u2, lim, self.dac_bits))
        else:
            command = (min(max(u1, -lim), lim), min(max(u2, -lim), lim))
        if self.delay > self._tol:
            self._pending.append((t + self.delay, *command))
        else:
            self.u1, self.u2 = command
        return True

    def _step(self, current_time: float, step_size: float) -> bool:
        """Process the releases and the sample due at ``current_time``; hold the torque over the step."""
        due = current_time + self._tol
        while self._pending and self._pending[0][0] <= due:
            _, self.u1, self.u2 = self._pending.popleft()
        if self._next_sample <= due:
            if not self._sample(current_time):
                return False
            self._k += 1
            self._next_sample = self._sample_time(self._k)
        self.t_next = self._next_event_after(current_time + step_size)
        if not math.isfinite(self.t_next):  # a master would step to it: never hand one inf or nan
            self.log_error(f"next event time t_next = {self.t_next!r} s after the step from t = {current_time!r} s")
            return False
        return True
