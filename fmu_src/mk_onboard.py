"""The MK robot's onboard computer: its sampling clock, and what it does at each sample.

Plain Python, standard library only, importable and testable without pythonfmu;
``MKRobotController`` only copies values between its FMU variables and an
:class:`Onboard`.

* :class:`SampleClock` — when the controller samples and when each sample's torque
  takes effect: sampling instants ``t_k = k·Ts + j_k`` (``j_k`` the jitter), the
  release of the torque computed at ``t_k`` at ``t_k + tau`` (``tau`` the computation
  delay), and the next instant a master must stop at (``t_next``).
* :class:`Onboard` — one step of the controller: the releases and the sample due, and
  at a sample the feedback (true state, or odometry (11) from the encoders), the
  reference (12)/(13), the control law (8)-(10) in its number format, the limits, the
  DAC and the counters.

Times within ``tol = 1e-9·Ts`` of each other are the same instant: the master steps
to ``t_next`` by adding step sizes, so a step ends within round-off of an event.

**Missed samples.**  The controller samples only at the start of a step.  A host that
steps it past a sampling instant — not at ``Ts``, not to ``t_next`` — makes it miss that
instant: a sampling instant ``t_j`` is *missed* when a step from ``t`` to ``t + h`` has
``t + tol < t_j < t + h - tol`` (stepped over), or when ``t_j < t - tol`` at the start of a
step and no earlier step accounted for it (a host that leaves a gap between its steps).
Instants before the host's first step are not counted (the run starts there); an instant
within ``tol`` of a step's end is the next step's, on time.  Release instants of a delay
are not samples.  The controller then samples late, at the start of the next step (the
latest instant due stands for all of them), and goes on from the first instant after it:
``t_next`` stays the next event after the step, and ``n_samples`` counts the samples taken,
late ones too.
"""

from __future__ import annotations

import math
import random
from collections import deque
from collections.abc import Mapping
from typing import NamedTuple, Protocol

from . import mk_arith, mk_model, mk_sensors
from .mk_law import control_float64, control_law, law_constants
from .mk_variables import ARITHMETIC, BODY_RATE, CONTROLLER, FEEDBACK, JITTER_DISTRIBUTIONS, MAX_STEPS

__all__ = [
    "INITIAL_OUTPUTS",
    "MAX_PASSED_INSTANTS",
    "SAMPLE_OUTPUTS",
    "STEP_OUTPUTS",
    "Inputs",
    "Measured",
    "NonFiniteTorques",
    "Onboard",
    "SampleClock",
]

Command = tuple[float, float]  # torques (u1, u2) [N·m]

#: The most jittered sampling instants one step may pass (each is drawn in order from the seeded
#: sequence): the master's cap on base steps, ``mk_variables.MAX_STEPS``.
MAX_PASSED_INSTANTS = MAX_STEPS
_MAX_PERIODS = 2.0**52  # beyond, k*Ts and (k + 1)*Ts may round to one float [periods]
_PARAMETERS = tuple(v.name for v in CONTROLLER if v.causality == "parameter")


class SampleClock:
    """Sampling instants and the release of each sample's torque.

    Parameters
    ----------
    Ts : float
        Sampling period [s], > 0.
    delay : float
        Computation delay tau [s], ``0 <= tau <= Ts``: the torque of the sample at ``t_k``
        takes effect at ``t_k + tau``; at most ``tol`` counts as none (at once).
    jitter : float
        Bound J [s] of the jitter, ``0 <= J < Ts``: ``t_k = k·Ts + j_k`` with ``j_k`` in [0, J).
    distribution : int
        ``j_k`` uniform on [0, J), or half-normal with sigma = J/3 cut just below J
        (``mk_variables.JITTER_DISTRIBUTIONS``).
    seed : int
        Seed of the jitter's sequence: ``j_0, j_1, ...`` are drawn in order of k from
        ``random.Random(seed)``, whatever order the instants are asked for in.
    """

    def __init__(
        self,
        Ts: float,
        delay: float = 0.0,
        jitter: float = 0.0,
        distribution: int = JITTER_DISTRIBUTIONS["uniform"],
        seed: int = 1,
    ) -> None:
        self.Ts, self.delay, self.jitter, self.distribution = Ts, delay, jitter, distribution
        self.tol = 1e-9 * Ts  # times closer than this are one instant [s]
        self._rng = random.Random(seed)
        self._times: list[float] = []  # the jittered sampling instants drawn so far
        self.k = 0  # index of the next sample
        self.next_sample = self.sample_time(0)  # t_k of the next sample [s]
        self._pending: deque[tuple[float, float, float]] = deque()  # (release time, u1, u2), oldest first
        self.n_missed = 0  # sampling instants stepped past without a sample at them (module docstring)
        self._accounted: int | None = None  # instants before this index are sampled or missed (None: no step yet)

    @property
    def pending(self) -> tuple[tuple[float, float, float], ...]:
        """The torques computed but not yet released: ``(release time [s], u1, u2)``, oldest first."""
        return tuple(self._pending)

    def sample_time(self, k: int) -> float:
        """t_k = k·Ts + j_k [s], with j_k drawn in order from the seeded sequence (j = 0 without jitter)."""
        if self.jitter == 0.0:
            return k * self.Ts  # nothing to draw: no list of instants, whatever k a late host asks for
        while len(self._times) <= k:
            n = len(self._times)
            if self.distribution == JITTER_DISTRIBUTIONS["uniform"]:
                j = self._rng.random() * self.jitter
            else:  # half-normal with sigma = J/3, kept below J
                j = min(abs(self._rng.gauss(0.0, self.jitter / 3.0)), math.nextafter(self.jitter, 0.0))
            self._times.append(n * self.Ts + j)
        return self._times[k]

    def release(self, t: float) -> Command | None:
        """Remove the torques released by ``t`` [s] (within ``tol``); the latest of them, or ``None``."""
        due = t + self.tol
        pending = self._pending
        released = None
        while pending and pending[0][0] <= due:
            _, u1, u2 = pending.popleft()
            released = (u1, u2)
        return released

    def sample_due(self, t: float) -> bool:
        """Whether the next sample is due at ``t`` [s] (within ``tol``)."""
        return self.next_sample <= t + self.tol

    def sampled(self, t: float, command: Command) -> Command | None:
        """The sample due was taken at ``t`` [s] and computed ``command``; move on to the next sample.

        Returns ``command`` if it takes effect at once (no delay), else ``None``: it is
        released at ``t + delay`` (:meth:`release`).

        The next sample is the first instant after ``t`` (beyond ``tol``): a sample taken late,
        after the host stepped past instants, stands for all the instants due (module docstring).
        """
        released: Command | None = command
        if self.delay > self.tol:
            self._pending.append((t + self.delay, *command))
            released = None
        self.k = self.count_until(t + self.tol, self.k + 1)
        self.next_sample = self.sample_time(self.k)
        return released

    def count_until(self, x: float, start: int = 0) -> int:
        """The number of sampling instants ``t_j <= x`` [s] (``x`` finite), but at least ``start``.

        That is the index of the first instant after ``x``.  Periodic instants are counted
        arithmetically; jittered ones are drawn in order from index ``start`` on.
        """
        if self.jitter == 0.0:
            n = max(start, math.floor(x / self.Ts) + 1)
            for _ in range(2):  # x / Ts is rounded: correct by one instant either way
                if n > start and (n - 1) * self.Ts > x:
                    n -= 1
            for _ in range(2):
                if n * self.Ts <= x:
                    n += 1
            return n
        n = start
        while self.sample_time(n) <= x:
            n += 1
        return n

    def passes_too_many(self, t: float, end: float) -> str | None:
        """Why the instants of the step from ``t`` to ``end`` [s] cannot be counted, or ``None``.

        Periodic instants are counted in constant time, up to ``2**52`` periods (beyond, ``k·Ts``
        no longer tells neighbouring instants apart).  Jittered instants are drawn one by one:
        a step may pass at most :data:`MAX_PASSED_INSTANTS` of them (a host's first step at a
        late ``t`` too, whose earlier instants are skipped).  A time that is not finite is no
        problem here (such a step counts nothing).
        """
        if not (math.isfinite(t) and math.isfinite(end)):
            return None
        periods = max(abs(t), abs(end)) / self.Ts
        if not periods <= _MAX_PERIODS:  # inf too
            return (
                f"the step from t = {t!r} s to {end!r} s reaches {periods:.4g} sampling periods of Ts = {self.Ts!r} s; "
                f"beyond {_MAX_PERIODS:.4g} the sampling instants k*Ts cannot be told apart"
            )
        ahead = periods - len(self._times)
        if self.jitter == 0.0 or ahead <= MAX_PASSED_INSTANTS:
            return None
        return (
            f"the step from t = {t!r} s to {end!r} s passes about {ahead:.4g} jittered sampling instants "
            f"of Ts = {self.Ts!r} s; at most {MAX_PASSED_INSTANTS:,} are drawn in one step"
        )

    def account(self, t: float, end: float) -> tuple[int, float | None]:
        """Count the instants the step from ``t`` to ``end`` [s] misses, after its sample (if one was due).

        Returns ``(how many, the first of them [s] or None)``; :attr:`n_missed` adds them up
        (the definition is the module docstring's).  A step with a time that is not finite
        counts nothing.
        """
        if not (math.isfinite(t) and math.isfinite(end)):
            return 0, None
        tol = self.tol
        if self._accounted is None:  # the host's first step: the run starts at t
            self._accounted = self.count_until(math.nextafter(t - tol, -math.inf))
        m = self._accounted
        behind = max(m, self.count_until(math.nextafter(t - tol, -math.inf), m))  # t_j < t - tol
        on_time = max(behind, self.count_until(t + tol, behind))  # sampled at t
        inside = max(on_time, self.count_until(math.nextafter(end - tol, -math.inf), on_time))  # t_j < end - tol
        missed = (behind - m) + (inside - on_time)
        self._accounted = inside
        self.n_missed += missed
        if missed == 0:
            return 0, None
        return missed, self.sample_time(m if behind > m else on_time)

    def next_event_after(self, end: float) -> float:
        """The first sampling or release instant after ``end`` [s], counting the events due at ``end``.

        A step that ends at ``end`` within ``tol`` of the next sample does not pass it: that
        sample is taken at the start of the next step, so the events after it count too —
        its release (``end + delay``) and the sample after it.  So does a step that passed
        the next sample (a host not stepping to ``t_next``): it is taken late, at ``end``, and
        the sample after it is the first instant after ``end``.
        """
        tol = self.tol
        if self.next_sample > end + tol:
            if not self._pending:
                return self.next_sample
            return min([self.next_sample, *(t for t, _, _ in self._pending if t > end + tol)])
        # sampled at the start of the next step: then its release, and the sample after it
        after = self.sample_time(self.count_until(end + tol, self.k + 1) if math.isfinite(end) else self.k + 1)
        candidates = [t for t, _, _ in self._pending if t > end + tol]
        if self.delay > tol:
            candidates.append(end + self.delay)
        candidates.append(after)
        return min(candidates)


class NonFiniteTorques(ArithmeticError):
    """The control law gave torques that are not finite at a sample; the message is one line."""

    def __init__(self, t: float, u1: float, u2: float) -> None:
        super().__init__(f"control law gave non-finite torques ({u1!r}, {u2!r}) at t = {t!r} s")
        self.t, self.u1, self.u2 = t, u1, u2


class Inputs(Protocol):
    """What the controller measures: any object with these attributes (the FMU itself, or :class:`Measured`)."""

    x: float
    y: float
    theta: float
    eta1: float
    eta2: float
    phi1: float
    phi2: float
    alpha_dot: float


class Measured(NamedTuple):
    """The controller's inputs at a sample: pose [m, m, rad], eta [m/s], wheel angles [rad], body rate [rad/s]."""

    x: float = 0.0
    y: float = 0.0
    theta: float = 0.0
    eta1: float = 0.0
    eta2: float = 0.0
    phi1: float = 0.0
    phi2: float = 0.0
    alpha_dot: float = 0.0


#: The outputs of ``MKRobotController``, by the step that sets them: at initialisation, at a
#: sample, at every step.  :class:`Onboard` has an attribute of each name; the FMU copies them.
INITIAL_OUTPUTS = ("exec_time", "ops_add", "ops_mul", "ops_trig")
SAMPLE_OUTPUTS = (
    "u1_cmd",
    "u2_cmd",
    "zeta1",
    "zeta2",
    "zeta1_d",
    "zeta2_d",
    "x_hat",
    "y_hat",
    "theta_hat",
    "eta1_hat",
    "eta2_hat",
    "alpha_dot_hat",
    "pose_error",
    "pose_error_max",
    "heading_error",
    "heading_error_max",
    "velocity_error",
    "velocity_error_max",
    "n_saturated",
    "n_samples",
    "n_overflow",
)
STEP_OUTPUTS = ("u1", "u2", "t_next", "n_missed")


class Onboard:
    """The sampled controller (8)-(10) with its onboard effects, stepped like the FMU.

    Parameters
    ----------
    values : Mapping
        Every parameter of ``mk_variables.CONTROLLER`` by name, accepted by
        ``mk_settings.controller_settings_problem`` (``mk_variables.parameter_defaults``
        gives the defaults with changes).

    Its attributes named in :data:`INITIAL_OUTPUTS`, :data:`SAMPLE_OUTPUTS` and
    :data:`STEP_OUTPUTS` are the FMU's outputs of those names (units as declared in
    ``mk_variables.CONTROLLER``).
    """

    def __init__(self, values: Mapping[str, float | int]) -> None:
        unknown = [name for name in values if name not in _PARAMETERS]
        if unknown:
            raise KeyError(f"{unknown[0]!r} is not a parameter; valid: {', '.join(_PARAMETERS)}")
        robot = mk_model.Robot(**{n: float(values[n]) for n in mk_model.Robot._fields})
        gains = mk_model.Controller(**{n: float(values[n]) for n in mk_model.Controller._fields})
        self.law = mk_model.ControlLaw(m=mk_model.coefficients(robot), **gains._asdict())
        self.constants = law_constants(self.law)
        self._reference = mk_model.trajectory(int(values["trajectory"]))
        self.clock = SampleClock(
            values["Ts"], values["delay"], values["jitter"], int(values["jitter_distribution"]), int(values["seed"])
        )
        self.u_max = values["u_max"]
        self.dac_bits = int(values["dac_bits"])
        self.feedback = int(values["feedback"])
        self.encoder_counts = int(values["encoder_counts"])
        self.velocity_estimator = int(values["velocity_estimator"])
        self.x0, self.y0, self.theta0 = values["x0"], values["y0"], values["theta0"]
        self._odometry: mk_sensors.OdometryState | None = None
        self._phi0 = (0.0, 0.0)  # the encoders' first reading
        self._alpha_dot = 0.0  # the body rate at the latest sample, for the odometry's body term
        self.body_rate = int(values["body_rate"])
        self.gyro = (values["gyro_bias"], values["gyro_noise"], values["gyro_lsb"])
        # the gyro's noise: its own seeded sequence, so that jitter and noise do not shift each other's draws
        self._gyro_rng = random.Random(f"gyro {int(values['seed'])}")
        self._history: deque[tuple[float, float, float]] = deque(maxlen=max(2, int(values["velocity_window"])))
        kind = values["arithmetic"]
        self._arith: mk_arith.Float64 | None = None  # None: the float64 law, control_float64
        if kind == ARITHMETIC["fixed"]:
            self._arith = mk_arith.Fixed(int(values["word_length"]), int(values["fraction_length"]))
        elif kind == ARITHMETIC["float32"]:
            self._arith = mk_arith.Float32()
        # the outputs (INITIAL_OUTPUTS, SAMPLE_OUTPUTS, STEP_OUTPUTS), as the FMU declares them
        counts = mk_arith.operation_counts()  # the law is straight-line code: the same operations at every sample
        self.ops_add, self.ops_mul, self.ops_trig = counts.add, counts.mul, counts.trig
        costs = int(values["cycles_add"]), int(values["cycles_mul"]), int(values["cycles_trig"])
        self.exec_time = mk_arith.execution_time(counts, values["clock_hz"], *costs)
        self.u1 = self.u2 = self.u1_cmd = self.u2_cmd = 0.0
        self.zeta1 = self.zeta2 = self.zeta1_d = self.zeta2_d = 0.0
        self.x_hat = self.y_hat = self.theta_hat = self.eta1_hat = self.eta2_hat = self.alpha_dot_hat = 0.0
        self.pose_error = self.pose_error_max = self.heading_error = self.heading_error_max = 0.0
        self.velocity_error = self.velocity_error_max = 0.0
        self.n_saturated = self.n_samples = self.n_overflow = self.n_missed = 0
        self.t_next = self.clock.next_event_after(0.0)
        #: The warning of the step that missed the first sampling instant (:meth:`missed_warning`), else None.
        self.warning: str | None = None

    def step(self, t: float, h: float, measured: Inputs) -> str | None:
        """One step of the controller from ``t`` to ``t + h`` [s], ``measured`` its inputs at ``t``.

        The torques released by ``t``, then the sample due at ``t`` (its torque in effect at
        once, or released later: :class:`SampleClock`), then the sampling instants the step
        misses (``n_missed``; :attr:`warning` says so at the first), then ``t_next``, the next
        event after ``t + h``.  Returns ``None``, or the one-line reason the step fails:
        torques that are not finite (the sample is then not taken: its outputs and the clock's
        sample index unchanged), a step whose instants cannot be counted
        (:meth:`SampleClock.passes_too_many`: nothing changes), or a next event time that is
        not finite (``t_next`` then holds it).
        """
        clock = self.clock
        self.warning = None
        too_many = clock.passes_too_many(t, t + h)
        if too_many is not None:
            return too_many
        released = clock.release(t)
        if released is not None:
            self.u1, self.u2 = released
        if clock.sample_due(t):
            try:
                command = self.sample(t, measured)
            except NonFiniteTorques as err:
                return str(err)
            released = clock.sampled(t, command)
            if released is not None:
                self.u1, self.u2 = released
        missed, first = clock.account(t, t + h)
        if missed and self.n_missed == 0:
            self.warning = self.missed_warning(t, h, missed, first)
        self.n_missed = clock.n_missed
        self.t_next = clock.next_event_after(t + h)
        if not math.isfinite(self.t_next):  # a master would step to it: never hand one inf or nan
            return f"next event time t_next = {self.t_next!r} s after the step from t = {t!r} s"
        return None

    def missed_warning(self, t: float, h: float, missed: int, first: float | None) -> str:
        """The one-line warning of the step from ``t`` by ``h`` [s] that missed the first ``missed`` instants."""
        clock = self.clock
        what = "sampling instant" if missed == 1 else "sampling instants"
        if clock.jitter > clock.tol:  # jittered instants fall inside steps of Ts: only t_next finds them
            advice = f"step the controller to its output t_next (with jitter = {clock.jitter!r} s, steps of Ts miss)"
        else:
            advice = f"set its parameter Ts to the host's step ({h!r} s), or step the controller at Ts (or to t_next)"
        return (
            f"the host stepped past {missed} {what} (the first at t = {first!r} s) in the step from t = {t!r} s "
            f"by {h!r} s: the controller samples only at the start of a step, every Ts = {clock.Ts!r} s, so it "
            f"now samples late, once per host step; output n_missed counts the instants missed; {advice}"
        )

    def sample(self, t: float, measured: Inputs) -> Command:
        """Sample at ``t`` [s]: feedback, reference, control law, limits, DAC, counters.

        Returns the torque command [N·m] to apply: clipped to ±u_max, through the DAC.
        Raises :class:`NonFiniteTorques` if the law's torques are not finite (or its
        arithmetic fails, e.g. ``cos(inf)``); no output changes then.
        """
        try:
            fb = self._feedback(t, measured)
            ref = self._reference(t)
            if self._arith is None:
                (u1, u2), (zeta1, zeta2) = control_float64(self.constants, *fb, ref)
            else:
                self._arith.reset()
                (u1, u2), (zeta1, zeta2) = control_law(self._arith, self.constants, *fb, ref)
                if self._arith.overflows:
                    self.n_overflow += 1
        except (ValueError, OverflowError, ZeroDivisionError):  # e.g. cos(inf): "math domain error"
            u1 = u2 = math.nan
        if not (math.isfinite(u1) and math.isfinite(u2)):
            raise NonFiniteTorques(t, u1, u2)
        self.x_hat, self.y_hat, self.theta_hat, self.eta1_hat, self.eta2_hat = fb
        self.zeta1, self.zeta2 = zeta1, zeta2
        self.zeta1_d, self.zeta2_d = ref[0]
        self.u1_cmd, self.u2_cmd = u1, u2
        lim = self.u_max
        if abs(u1) > lim or abs(u2) > lim:
            self.n_saturated += 1
        self.n_samples += 1
        if self.feedback != FEEDBACK["ideal"]:  # ideal feedback: both errors stay 0
            self.pose_error = math.hypot(fb[0] - measured.x, fb[1] - measured.y)
            self.velocity_error = max(abs(fb[3] - measured.eta1), abs(fb[4] - measured.eta2))
            self.pose_error_max = max(self.pose_error_max, self.pose_error)
            self.heading_error = abs(fb[2] - measured.theta)
            self.heading_error_max = max(self.heading_error_max, self.heading_error)
            self.velocity_error_max = max(self.velocity_error_max, self.velocity_error)
        if self.dac_bits:
            return mk_sensors.dac(u1, lim, self.dac_bits), mk_sensors.dac(u2, lim, self.dac_bits)
        return min(max(u1, -lim), lim), min(max(u2, -lim), lim)

    def _feedback(self, t: float, measured: Inputs) -> tuple[float, float, float, float, float]:
        """(x, y, theta, eta1, eta2) the control law uses at the sample at ``t``."""
        if self.feedback == FEEDBACK["ideal"]:
            return measured.x, measured.y, measured.theta, measured.eta1, measured.eta2
        m = self.law.m
        phi1 = mk_sensors.encoder_angle(measured.phi1, self.encoder_counts)
        phi2 = mk_sensors.encoder_angle(measured.phi2, self.encoder_counts)
        alpha_dot = self._body_rate(measured.alpha_dot)
        if self._odometry is None:
            self._phi0 = (phi1, phi2)
            self._odometry = mk_sensors.odometry_start(self.x0, self.y0, self.theta0, phi1, phi2)
        else:
            # the body's turn since the latest sample: trapezoidal rule on the sampled rate (0 when alpha_dot = 0)
            dalpha = 0.5 * (self._alpha_dot + alpha_dot) * (t - self._history[-1][0])
            self._odometry = mk_sensors.odometry_update(
                self._odometry, phi1, phi2, m.R, m.d, self.theta0, self._phi0, dalpha
            )
        self._alpha_dot = self.alpha_dot_hat = alpha_dot
        self._history.append((t, phi1, phi2))
        times = [h[0] for h in self._history]
        w1 = mk_sensors.wheel_rate(times, [h[1] for h in self._history], self.velocity_estimator)
        w2 = mk_sensors.wheel_rate(times, [h[2] for h in self._history], self.velocity_estimator)
        o = self._odometry
        return o.x, o.y, o.theta, 0.5 * m.R * w1, 0.5 * m.R * w2

    def _body_rate(self, alpha_dot: float) -> float:
        """The body rate [rad/s] the odometry uses for the plant's ``alpha_dot``: as is, through the gyro, or 0."""
        if self.body_rate == BODY_RATE["plant"]:
            return alpha_dot
        if self.body_rate == BODY_RATE["none"]:
            return 0.0
        bias, noise, lsb = self.gyro
        draw = self._gyro_rng.gauss(0.0, noise) if noise > 0.0 else 0.0
        return mk_sensors.gyro_rate(alpha_dot, bias, draw, lsb)
