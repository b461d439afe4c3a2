"""A multi-rate co-simulation master over :class:`cosim.fmu.FmuInstance`.

Time is ``t_k = t0 + k·dt`` from an integer counter.  An instance steps every
``n_i``-th base step with step size ``n_i·dt``, unless it is *event-driven*: an
instance with a Real output ``t_next`` says after every step (and after
initialisation) where its next step must end, and the master steps it exactly
there (variable communication steps, FMI 2.0 ``canHandleVariableCommunicationStepSize``).
The other instances' steps are cut at those instants, so that a sampled
controller's sampling instant, jittered or not, and the instant its delayed
torque takes effect are communication points.  An event time within
``1e-9·dt`` of a grid point is that grid point, so a periodic controller steps
on the grid exactly.

Data exchange at a communication point ``t``:

* **Gauss-Seidel** (default): due instances step one after the other in the
  given order; each reads the newest outputs of its sources just before it
  steps.  With the controller first, its torque computed from samples at
  ``t_k`` acts on the plant over ``[t_k, t_k + Ts)``: no hidden delay.
* **Jacobi**: every due instance reads the outputs as they were at ``t``,
  then all step; the outputs of a step ``[t, t + h)`` become visible at
  ``t + h``.  The plant then receives the torque computed one controller
  sample earlier: one sample of delay.

Recording, one row per base step from ``t0`` to the stop time: an *output*
column holds the output as the master sees it at ``t_k`` (after the
instance's step that ended at or before ``t_k``); an *input* column holds the
value applied over the step that starts at ``t_k`` (the final row repeats the
last applied value).  Communication points between grid points are not recorded.

The parts, each usable alone:

* :class:`Schedule`: the clock.  Grid counters, event instants, snapping, cuts,
  which instances are due at each communication point and which points are grid
  rows.  Pure Python, no FMUs: it is fed the ``t_next`` values.
* :class:`Exchange`: the instances' ports and steppers, who feeds whom, and the
  two exchanges (:meth:`Exchange.gauss_seidel`, :meth:`Exchange.jacobi`).
* :class:`Recorder`: the rows, preallocated, one per base step.

:func:`simulate` drives them.  While every event falls on its instance's own grid
(a periodic controller without delay or jitter: the common case) the schedule
repeats with the period of the step counts, and :func:`simulate` steps through a
precomputed :meth:`Schedule.grid_pattern` instead, checking each ``t_next``
against the grid time the pattern expects; at the first one that differs it hands
over to the general loop at that communication point, before anything steps
there.  Both give the same calls with the same arguments, so the same results to
the bit.
"""

from __future__ import annotations

import math
import operator
import struct
from collections.abc import Callable, Collection, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple, Protocol

import numpy as np

from .fmu import FmuError
from .system import Connection  # re-exported: the master's callers name connections with it

__all__ = [
    "PROGRESS_EVERY",
    "Connection",
    "Exchange",
    "Instance",
    "Interrupted",
    "PatternStep",
    "Port",
    "Recorder",
    "Schedule",
    "SimulationResult",
    "Step",
    "simulate",
]

#: Base steps between two calls of :func:`simulate`'s ``progress`` callback.
PROGRESS_EVERY = 1000

#: Longest repeating schedule (in base steps) that :func:`simulate` precomputes for its fast path.
_MAX_PATTERN = 4096


class Interrupted(Exception):
    """The ``should_stop`` callback of :func:`simulate` asked to stop; nothing is returned."""


@dataclass
class SimulationResult:
    """Rows recorded by :func:`simulate`.

    ``data[:, 0]`` is time [s]; ``columns`` names every column.  ``status`` is
    ``"ok"`` or ``"failed"`` (then ``message`` says why, as ``"<instance>: <reason>"``,
    ``failed_instance`` names the instance, and the rows end at the last
    communication point reached).
    """

    columns: list[str]
    data: np.ndarray
    status: str = "ok"
    message: str | None = None
    integers: dict[str, int] = field(default_factory=dict)
    n_instance_steps: dict[str, int] = field(default_factory=dict)
    failed_instance: str | None = None

    def column(self, name: str) -> np.ndarray:
        """The column ``name`` (e.g. ``"plant.x"``)."""
        return self.data[:, self.columns.index(name)]


class Port(Protocol):
    """Reader/writer of a fixed list of Real variables (:class:`cosim.fmu.RealPort`)."""

    def get(self) -> list[float]: ...

    def set(self, values: Sequence[float]) -> None: ...


class Instance(Protocol):
    """What :func:`simulate` uses of an initialised :class:`cosim.fmu.FmuInstance`."""

    def names(self, causality: str, type_: str = "Real") -> list[str]: ...

    def real_port(self, names: Sequence[str]) -> Port: ...

    def stepper(self) -> Callable[[float, float], None]: ...

    def get_integers(self, names: Sequence[str]) -> list[int]: ...


def _split(qualified: str) -> tuple[str, str]:
    instance, _, variable = qualified.partition(".")
    return instance, variable


# -- the schedule ---------------------------------------------------------------------------------------


#: One instance's communication step, as :meth:`Schedule.plan` gives it:
#: ``(instance, h, end)``, the step size ``h`` [s] and where the step ends [s].
#: A plain tuple: one is made per instance and communication point.
Step = tuple[str, float, float]


class PatternStep(NamedTuple):
    """One step in a :meth:`Schedule.grid_pattern`: instance ``name`` steps over ``m`` base steps.

    Its step size is ``step_counts[name]·dt`` when ``whole`` (an uncut own step),
    else the end's grid time minus the start's, ``t_{k+m} - t_k`` (an event-driven
    instance, or a grid instance's step cut at another's event).
    """

    name: str
    m: int
    whole: bool


class Schedule:
    """The master's clock: when each instance steps, and by how much.  No FMUs.

    A *grid* instance ``i`` steps from ``t_k`` to ``t_{k + n_i}`` with
    ``h = n_i·dt``, unless an event-driven instance's event lies inside that
    step: then the step is cut there (``h = event - t``) and the rest follows.
    An *event-driven* instance steps from ``t`` to the time ``t_next`` it
    published (:meth:`snap`-ped to the grid within ``1e-9·dt``, and at most the
    stop time).  A communication point is the earliest of the next grid row and
    every instance's step end; the instances due there are those whose step ends
    there, in ``order``.

    Use: at each communication point :attr:`t`, take :meth:`due`, then (unless
    :attr:`finished`) :meth:`plan` their steps from the ``t_next`` the due
    event-driven instances publish, step them, and :meth:`advance`.

    Parameters
    ----------
    step_counts : mapping
        Instance name to ``n_i >= 1`` (base steps per own step).  Required for grid
        instances.  For an event-driven instance it is optional and only says where
        its events are expected (every ``n_i·dt``), for :meth:`grid_pattern`.
    order : sequence of str
        Every instance once, in stepping order (Gauss-Seidel order).
    event_driven : collection of str
        The instances that publish ``t_next``.
    dt : float
        Base step [s].
    n_steps : int
        Number of base steps; the stop time is ``t0 + n_steps·dt``.
    t0 : float
        Start time [s].

    Attributes
    ----------
    t : float
        The current communication point [s].
    k : int
        Index of the grid row at or after :attr:`t` (rows done so far).
    """

    t: float
    k: int
    _row_time: float  # time of grid row k

    def __init__(
        self,
        step_counts: Mapping[str, int],
        order: Sequence[str],
        event_driven: Collection[str],
        *,
        dt: float,
        n_steps: int,
        t0: float = 0.0,
    ) -> None:
        self.order = tuple(order)
        if len(set(self.order)) != len(self.order):
            raise ValueError(f"order = {list(order)!r} names an instance twice")
        unknown = [n for n in event_driven if n not in self.order]
        if unknown:
            raise ValueError(f"event-driven instance {unknown[0]!r} is not in order = {list(order)!r}")
        self.clocked = tuple(n for n in self.order if n in event_driven)
        self.step_counts: dict[str, int] = {}
        for n in self.order:
            if n not in step_counts:
                if n in self.clocked:
                    continue
                raise ValueError(f"no step count for {n!r}, which publishes no t_next")
            count = step_counts[n]
            try:
                self.step_counts[n] = operator.index(count)
            except TypeError:
                raise ValueError(f"step count of {n} = {count!r}; it must be an integer >= 1") from None
            if count < 1:
                raise ValueError(f"step count of {n} = {count!r}; it must be an integer >= 1")
        grid = [n for n in self.order if n not in event_driven]
        if operator.index(n_steps) < 0:
            raise ValueError(f"n_steps = {n_steps!r}; it must be >= 0")
        uneven = [n for n in grid if n_steps % self.step_counts[n]]
        if uneven:  # its last step would end after the stop time
            n = uneven[0]
            raise ValueError(f"n_steps = {n_steps} is not a multiple of the step count {self.step_counts[n]} of {n}")
        self.dt, self.n_steps, self.t0 = dt, n_steps, t0
        self.t_stop = t0 + n_steps * dt
        self._is_clocked = set(self.clocked)
        self._tolerance = 1e-9 * dt
        self._count = {n: self.step_counts[n] for n in grid}
        self.resume(0)

    # -- state ------------------------------------------------------------------------------------------

    def row_time(self, k: int) -> float:
        """Time of grid row ``k``: ``t0 + k·dt`` [s]."""
        return self.t0 + k * self.dt

    @property
    def at_row(self) -> bool:
        """Whether :attr:`t` is a grid row (row :attr:`k`), i.e. recorded."""
        return self.t == self._row_time

    @property
    def finished(self) -> bool:
        """Whether :attr:`t` is the stop time: nothing steps any more."""
        return self.t == self._row_time and self.k == self.n_steps

    def due(self) -> list[str]:
        """The instances whose step ends at :attr:`t`, in ``order``."""
        t, end = self.t, self._end
        return [n for n in self.order if end[n] == t]

    def snap(self, t: float) -> float:
        """``t`` [s], or the grid point within ``1e-9·dt`` of it (so that an ideal clock is periodic).

        Within four ulps of the grid point at least: past about 4.5e6 base steps an ulp of t
        exceeds ``1e-9·dt``, and an instant an instance computes as ``m·Ts`` may lie one ulp
        from ``t0 + k·dt`` (a test runs such a schedule to 6.4e6 steps).
        """
        try:
            g = self.t0 + round((t - self.t0) / self.dt) * self.dt
        except (ValueError, OverflowError):  # nan, inf: no grid point (plan rejects nan, clips inf)
            return t
        return g if abs(g - t) <= max(self._tolerance, 4.0 * math.ulp(g)) else t

    # -- one communication point -----------------------------------------------------------------------

    def plan(self, due: Sequence[str], t_next: Mapping[str, float]) -> list[Step]:
        """The step of each instance in ``due`` (same order), from the ``t_next`` [s] of the event-driven ones.

        Raises
        ------
        FmuError
            An event-driven instance asks for a step that does not advance
            (``t_next <= t`` after snapping); ``instance`` names it.
        """
        t, end, clocked = self.t, self._end, self._is_clocked
        ends: dict[str, float] = {}  # of the due event-driven instances
        for n in due:
            if n in clocked:
                t_end = self.snap(t_next[n])
                if not t_end > t:
                    raise FmuError(
                        f"asks for its next step to end at t = {t_end!r} s, not after t = {t!r} s", instance=n
                    )
                ends[n] = min(t_end, self.t_stop)
        if len(ends) == len(due):
            return [(n, ends[n] - t, ends[n]) for n in due]
        first = None  # the first event after t: grid steps are cut there
        for n in self.clocked:
            e = ends[n] if n in ends else end[n]
            if e > t and (first is None or e < first):
                first = e
        steps = []
        for n in due:
            if n in ends:
                steps.append((n, ends[n] - t, ends[n]))
                continue
            target = self._own_end[n]
            cut = target if first is None or target <= first else first
            whole = cut == target and t == self._own_start[n]
            steps.append((n, self._count[n] * self.dt if whole else cut - t, cut))
        return steps

    def advance(self, steps: Sequence[Step]) -> None:
        """Take ``steps`` (from :meth:`plan`) and move :attr:`t` to the next communication point."""
        end, count, own_end = self._end, self._count, self._own_end
        for n, _, e in steps:
            end[n] = e
            if n in count and e == own_end[n]:
                self._own_start[n] = own_end[n]
                own = self._own[n] = self._own[n] + count[n]
                own_end[n] = self.t0 + own * self.dt
        if self.t == self._row_time:
            self.k += 1
            self._row_time = self.t0 + self.k * self.dt
        t = self._row_time
        for e in end.values():
            if e < t:
                t = e
        self.t = t

    # -- the repeating case -----------------------------------------------------------------------------

    def grid_pattern(self, max_period: int = _MAX_PATTERN) -> tuple[tuple[PatternStep, ...], ...] | None:
        """The steps at each base step while every event falls on its instance's own grid.

        If every event-driven instance ``i`` asks, at each of its steps from ``t_k``,
        for ``t_next = t_{k + n_i}``, every communication point is a grid row and the
        schedule repeats every ``lcm(n_i)`` base steps.  Entry ``k % len(pattern)``
        lists, in ``order``, the steps at row ``k``; an event-driven instance's entry
        is where its ``t_next`` must be checked.

        Returns
        -------
        tuple or None
            None when there is no such pattern: an event-driven instance without a
            step count, ``n_steps`` not a multiple of every step count, or a period
            longer than ``max_period`` base steps.
        """
        if self.n_steps < 1 or any(n not in self.step_counts for n in self.order):
            return None
        counts = self.step_counts
        if any(self.n_steps % c for c in counts.values()):
            return None
        period = min(math.lcm(*counts.values()), self.n_steps)
        if period > max_period:
            return None
        periods = [counts[n] for n in self.clocked]
        pattern = []
        for r in range(period):
            entries = []
            events = [p * (r // p + 1) for p in periods]  # next event of each after r (an event at r is done)
            on_event = any(r % p == 0 for p in periods)
            for n in self.order:
                c = counts[n]
                if n in self._is_clocked:
                    if r % c == 0:
                        entries.append(PatternStep(n, c, False))
                elif r % c == 0 or on_event:  # its own grid, or a cut: where its last step ended
                    own_end = c * (r // c + 1)
                    end = min([own_end, *events])
                    entries.append(PatternStep(n, end - r, end == own_end and r % c == 0))
            pattern.append(tuple(entries))
        return tuple(pattern)

    def resume(self, k: int) -> None:
        """Go to grid row ``k`` (before anything steps there) of a run whose events fell on their own grids.

        Row 0 is the start of every run.  For ``k > 0`` it is the state that
        stepping along :meth:`grid_pattern` reaches, so that the general loop can
        take over from the fast one where an event leaves the grid; every
        instance needs a step count then.
        """
        t0, dt, counts = self.t0, self.dt, self.step_counts
        if k and any(n not in counts for n in self.order):
            raise ValueError(f"cannot resume at row {k}: not every instance has a step count")
        self.k = k
        self.t = self._row_time = t0 + k * dt if k else t0
        periods = [counts.get(n, 1) for n in self.clocked]
        events = [p * (k // p + 1) for p in periods]  # the next event of each after row k
        on_event = any(k % p == 0 for p in periods)
        self._end: dict[str, float] = {}  # where each instance's current step ends
        # grid instances: the grid index where the current own step ends, its time, and its start time
        self._own: dict[str, int] = {}
        self._own_end: dict[str, float] = {}
        self._own_start: dict[str, float] = {}
        for n in self.order:
            if n in self._is_clocked:
                p = counts.get(n, 1)
                self._end[n] = self.t if k % p == 0 else t0 + p * (k // p + 1) * dt
                continue
            c = self._count[n]
            start, own = c * (k // c), c * (k // c + 1)  # the own step around row k
            end = k if k % c == 0 or on_event else min([own, *events])  # of the step under way (k: due now)
            if end == own:  # the step under way completes the own step: advance() has moved on already
                start, own = own, own + c
            self._end[n] = self.t if end == k else t0 + end * dt
            self._own[n] = own
            self._own_end[n] = t0 + own * dt
            self._own_start[n] = t0 + start * dt if start else t0


# -- the exchange -----------------------------------------------------------------------------------------


#: How one instance's input values are taken from the outputs of all: ``(src, pick)`` gives
#: ``pick(outputs[src])`` when every input comes from instance ``src`` (one C call of an
#: ``operator.itemgetter``: the common case), else ``pick(outputs)`` with ``src = -1``.
_Feed = tuple[int, Callable[[Any], Sequence[float]]]


#: One instance's index, its :data:`_Feed` and its input setter, stepper and output getter.
_Calls = tuple[
    int,
    int,
    Callable[[Any], Sequence[float]],
    Callable[[Sequence[float]], None],
    Callable[[float, float], None],
    Callable[[], Sequence[float]],
]


def _feeder(sources: Sequence[int], picks: Sequence[int], constants: Sequence[float]) -> _Feed:
    """The :data:`_Feed` of one instance.

    Input ``j`` is element ``picks[j]`` of the outputs of ``sources`` laid end to
    end and followed by ``constants`` (the start values of unconnected inputs).
    """
    if len(picks) == 1:
        only = picks[0]
        get: Callable[[Sequence[float]], Sequence[float]] = lambda pool: (pool[only],)  # noqa: E731
    else:
        get = operator.itemgetter(*picks)  # a tuple of the picks
    if len(sources) == 1 and not constants:
        return sources[0], get
    rest = list(constants)

    def feed(outputs: Sequence[Sequence[float]]) -> Sequence[float]:
        pool: list[float] = []
        for s in sources:
            pool += outputs[s]
        return get(pool + rest)

    return -1, feed


def _blamed(err: FmuError, name: str) -> FmuError | None:
    """A copy of ``err`` naming instance ``name`` (the master's name for it), or None if it already does."""
    return None if err.instance == name else FmuError(str(err), instance=name)


class Exchange:
    """The instances' ports and steppers, and the values passed between them.

    Two exchanges, for one communication point ``t`` and the steps planned there:

    * :meth:`gauss_seidel`: the due instances step one after the other in the
      given order; each reads the newest outputs of its sources just before it
      steps (an output of a step is visible as soon as the step returns).
    * :meth:`jacobi`: every due instance reads the outputs visible at ``t``, then
      all step; the outputs of a step become visible when it ends, at
      :meth:`reveal` of the point where it ends.

    Parameters
    ----------
    instances : mapping
        Instance name to an initialised instance (:class:`Instance`); its output
        and input values are read once here.
    connections : sequence of Connection
        Output-to-input couplings by name; a later one to the same input wins.

    Raises
    ------
    KeyError
        A connection names a variable that is not a Real output (input) of its instance.

    Attributes
    ----------
    names : list of str
        The instances, in the order of ``instances``.
    output_names, input_names : dict
        Instance name to its Real outputs (inputs), in value-reference order.
    index : dict
        Instance name to its position in :attr:`names`.
    clock : dict
        Event-driven instance name to the index of ``t_next`` among its outputs.
    steps_done : list of int
        Steps each instance has completed, in the order of :attr:`names`.
    """

    def __init__(self, instances: Mapping[str, Instance], connections: Sequence[Connection]) -> None:
        names = list(instances)
        self.names = names
        self.index = {n: i for i, n in enumerate(names)}
        self.output_names = {n: instances[n].names("output") for n in names}
        self.input_names = {n: instances[n].names("input") for n in names}
        out_ports = [instances[n].real_port(self.output_names[n]) for n in names]
        in_ports = [instances[n].real_port(self.input_names[n]) for n in names]
        self._get = [p.get for p in out_ports]
        self._set = [p.set for p in in_ports]
        # outputs as the master sees them (Jacobi: not those of a step that has not ended yet)
        self._outputs: list[Sequence[float]] = [get() for get in self._get]
        # values applied over the current step; unconnected inputs keep their start values
        self._inputs: list[Sequence[float]] = [p.get() for p in in_ports]
        feeds: list[dict[int, tuple[int, int]]] = [{} for _ in names]  # input index -> (source, output index)
        for c in connections:
            src, src_var = _split(c.source)
            dst, dst_var = _split(c.target)
            for inst, var, kind, table in (
                (src, src_var, "output", self.output_names),
                (dst, dst_var, "input", self.input_names),
            ):
                if inst not in instances or var not in table[inst]:
                    raise KeyError(f"connection {c.source} -> {c.target}: {inst}.{var} is not a Real {kind}")
            feeds[self.index[dst]][self.input_names[dst].index(dst_var)] = (
                self.index[src],
                self.output_names[src].index(src_var),
            )
        self._feed = [self._make_feed(i, feeds[i]) for i in range(len(names))]
        self._step = [instances[n].stepper() for n in names]
        self._pending: list[Sequence[float] | None] = [None] * len(names)  # Jacobi: outputs of unended steps
        self.steps_done = [0] * len(names)
        self._calls: dict[str, _Calls] = {  # per instance: its index, feed and per-step callables
            n: (i, *self._feed[i], self._set[i], self._step[i], self._get[i]) for i, n in enumerate(names)
        }
        self.clock = {n: self.output_names[n].index("t_next") for n in names if "t_next" in self.output_names[n]}

    def _make_feed(self, i: int, feeds: Mapping[int, tuple[int, int]]) -> _Feed:
        """The feed of instance ``i`` from its connected inputs (input index to source and output index)."""
        if not feeds:
            constant = tuple(self._inputs[i])
            return -1, lambda outputs: constant
        sources = list(dict.fromkeys(src for src, _ in feeds.values()))
        offset, place = 0, {}
        for s in sources:
            place[s] = offset
            offset += len(self.output_names[self.names[s]])
        start = self._inputs[i]
        picks: list[int] = []
        constants: list[float] = []
        for j in range(len(start)):
            if j in feeds:
                src, index = feeds[j]
                picks.append(place[src] + index)
            else:
                picks.append(offset + len(constants))
                constants.append(start[j])
        return _feeder(sources, picks, constants)

    # -- what the master sees --------------------------------------------------------------------------

    @property
    def outputs(self) -> dict[str, Sequence[float]]:
        """Instance name to its outputs as the master sees them now."""
        return dict(zip(self.names, self._outputs, strict=True))

    @property
    def inputs(self) -> dict[str, Sequence[float]]:
        """Instance name to the input values it was given last (its start values before)."""
        return dict(zip(self.names, self._inputs, strict=True))

    def seen(self) -> list[Sequence[float]]:
        """A snapshot of the outputs as seen now, in the order of :attr:`names`."""
        return self._outputs.copy()

    def t_next(self, name: str) -> float:
        """The ``t_next`` [s] that event-driven instance ``name`` published, as the master sees it."""
        return self._outputs[self.index[name]][self.clock[name]]

    @property
    def published(self) -> Mapping[str, float]:
        """A live view: event-driven instance name to its :meth:`t_next` [s] (for :meth:`Schedule.plan`)."""
        return _Published(self)

    # -- the two exchanges ------------------------------------------------------------------------------

    def gauss_seidel(self, t: float, steps: Sequence[Step]) -> None:
        """Step the instances of ``steps`` from ``t`` [s] in that order, each with the newest outputs.

        Raises
        ------
        FmuError
            A call on an instance failed; ``instance`` names it (its key in ``instances``).
        """
        outputs, inputs, done, calls = self._outputs, self._inputs, self.steps_done, self._calls
        for n, h, _ in steps:
            i, src, pick, set_, step, get = calls[n]
            try:
                values = inputs[i] = pick(outputs[src]) if src >= 0 else pick(outputs)
                set_(values)
                step(t, h)
                outputs[i] = get()
            except FmuError as err:
                blamed = _blamed(err, n)
                if blamed is None:
                    raise
                raise blamed from err
            done[i] += 1

    def jacobi(self, t: float, steps: Sequence[Step]) -> None:
        """All instances of ``steps`` read the outputs visible at ``t`` [s], then all step.

        Their new outputs stay hidden until :meth:`reveal` at the end of their step.

        Raises
        ------
        FmuError
            A call on an instance failed; ``instance`` names it (its key in ``instances``).
        """
        outputs, inputs, done, pending, calls = self._outputs, self._inputs, self.steps_done, self._pending, self._calls
        n = ""
        try:
            for n, _, _ in steps:
                i, src, pick, set_, _, _ = calls[n]
                values = inputs[i] = pick(outputs[src]) if src >= 0 else pick(outputs)
                set_(values)
            for n, h, _ in steps:
                i, _, _, _, step, _ = calls[n]
                step(t, h)
                done[i] += 1
            for n, _, _ in steps:
                i, _, _, _, _, get = calls[n]
                pending[i] = get()
        except FmuError as err:  # n: the instance of the call that raised (each loop sets it first)
            blamed = _blamed(err, n)
            if blamed is None:
                raise
            raise blamed from err

    def reveal(self, due: Sequence[str]) -> None:
        """Jacobi: the outputs of the steps that end now (those of ``due``) become visible."""
        pending, index = self._pending, self.index
        for n in due:
            i = index[n]
            values = pending[i]
            if values is not None:
                self._outputs[i] = values
                pending[i] = None


class _Published(Mapping[str, float]):
    """:attr:`Exchange.published`: the ``t_next`` outputs, read when asked."""

    def __init__(self, exchange: Exchange) -> None:
        self._outputs, self._index, self._clock = exchange._outputs, exchange.index, exchange.clock

    def __getitem__(self, name: str) -> float:
        return self._outputs[self._index[name]][self._clock[name]]

    def __iter__(self) -> Iterator[str]:
        return iter(self._clock)

    def __len__(self) -> int:
        return len(self._clock)


# -- the recorder -------------------------------------------------------------------------------------------


class Recorder:
    """The rows of a run, one per base step, in memory allocated at the start.

    Row layout: time, then for each instance its outputs, then its inputs.
    :meth:`record` writes a row and counts it; ``write`` (same arguments) only
    writes it, for a caller that sets :attr:`n_rows` itself.

    Parameters
    ----------
    layout : sequence of (str, sequence of str, sequence of str)
        Instance name, output names, input names; columns follow this order.
    n_rows : int
        Rows to hold (``n_steps + 1``).  Allocated at once: :class:`MemoryError`
        here, before anything runs, if they do not fit.

    Attributes
    ----------
    columns : list of str
        ``"time"``, then ``"instance.variable"`` of every column.
    n_rows : int
        Rows written so far (one more than the last row index written).
    """

    def __init__(self, layout: Sequence[tuple[str, Sequence[str], Sequence[str]]], n_rows: int) -> None:
        self.columns = ["time"]
        for name, outputs, inputs in layout:
            self.columns += [f"{name}.{v}" for v in outputs] + [f"{name}.{v}" for v in inputs]
        self._data = np.empty((n_rows, len(self.columns)))
        self.n_rows = 0
        self.write = self._writer(len(layout))

    def record(self, k: int, t: float, outputs: Sequence[Sequence[float]], inputs: Sequence[Sequence[float]]) -> None:
        """Write row ``k``: grid time ``t`` [s], each instance's ``outputs`` as seen at ``t``, ``inputs`` applied.

        Both sequences are in layout order; ``inputs`` are the values applied over
        the step from ``t`` (the last applied ones in the final row).
        """
        self.write(k, t, outputs, inputs)
        self.n_rows = k + 1

    def _writer(
        self, n_instances: int
    ) -> Callable[[int, float, Sequence[Sequence[float]], Sequence[Sequence[float]]], None]:
        """``write``: one ``struct.pack_into`` of the whole row into the array's memory.

        With the row's parts unpacked into the call (two instances, measured alone:
        0.45 µs a row) instead of first joined into a list in a loop (three times as
        long) or assigned to a NumPy row (twice as long, plus building the list).
        """
        pack = struct.Struct(f"@{len(self.columns)}d").pack_into  # native, as the array: a memcpy per value
        buffer, size = self._data.data.cast("B"), 8 * len(self.columns)

        def write(k: int, t: float, outputs: Sequence[Sequence[float]], inputs: Sequence[Sequence[float]]) -> None:
            row = [t]
            for out, inp in zip(outputs, inputs, strict=True):
                row += out
                row += inp
            pack(buffer, size * k, *row)

        def write_1(k: int, t: float, outputs: Sequence[Sequence[float]], inputs: Sequence[Sequence[float]]) -> None:
            pack(buffer, size * k, t, *outputs[0], *inputs[0])

        def write_2(k: int, t: float, outputs: Sequence[Sequence[float]], inputs: Sequence[Sequence[float]]) -> None:
            pack(buffer, size * k, t, *outputs[0], *inputs[0], *outputs[1], *inputs[1])

        return {1: write_1, 2: write_2}.get(n_instances, write)

    def rows(self) -> np.ndarray:
        """The rows recorded (a copy of them if fewer than allocated: the rest is freed)."""
        if self.n_rows == len(self._data):
            return self._data
        return self._data[: self.n_rows].copy()


# -- the master -----------------------------------------------------------------------------------------------


def _run_on_grid(
    pattern: Sequence[Sequence[PatternStep]],
    schedule: Schedule,
    exchange: Exchange,
    recorder: Recorder,
    jacobi: bool,
    should_stop: Callable[[], bool] | None,
    progress: Callable[[int], None] | None,
) -> int:
    """Step along ``pattern`` from row 0 while every ``t_next`` is the grid time it expects.

    The same calls as the general loop in :func:`simulate` makes for such a run
    (:meth:`Exchange.gauss_seidel` or :meth:`Exchange.jacobi` written out, with what
    they look up per step bound once).  Returns the row where to hand over (before
    anything stepped there): the first whose ``t_next`` left the grid, or ``n_steps``.
    """
    t0, dt, n_steps, snap = schedule.t0, schedule.dt, schedule.n_steps, schedule.snap
    index, clock, count, calls = exchange.index, exchange.clock, schedule.step_counts, exchange._calls
    rows = []  # per row of the pattern: its index, its steps and its checks
    for r, row in enumerate(pattern):
        # per step: the instance, its base steps, its whole step size [s] or None (then t_{k+m} - t_k),
        # and its feed, input setter, stepper and output getter (see Exchange._calls)
        steps = []
        for s in row:
            i, src, pick, set_, step, get = calls[s.name]
            steps.append((i, s.m, count[s.name] * dt if s.whole else None, src, pick, set_, step, get))
        # the event-driven instances due there, their base steps, where their t_next is
        checks = tuple((index[s.name], s.m, clock[s.name]) for s in row if s.name in clock)
        rows.append((r, tuple(steps), checks))
    period = len(rows)  # n_steps is a multiple of every step count, so of the period
    outputs, inputs, done, pending = exchange._outputs, exchange._inputs, exchange.steps_done, exchange._pending
    write = recorder.write
    i = -1  # the instance whose call is under way
    for start in range(0, n_steps, period):
        for r, plan, checks in rows:
            k = start + r
            t = t0 + k * dt
            if jacobi:  # the outputs of steps that end now become visible
                for i, _, _, _, _, _, _, _ in plan:
                    values = pending[i]
                    if values is not None:
                        outputs[i] = values
                        pending[i] = None
            for i, m, c in checks:
                e = t0 + (k + m) * dt
                t_next = outputs[i][c]
                if t_next != e and snap(t_next) != e:
                    recorder.n_rows = k
                    return k
            if should_stop is not None and should_stop():
                raise Interrupted(f"stopped at t = {t!r} s")
            seen = outputs if jacobi else outputs.copy()  # outputs at t, before anyone steps
            try:
                if jacobi:  # all read the outputs visible at t, then all step
                    for i, _, _, src, pick, set_, _, _ in plan:
                        values = inputs[i] = pick(outputs[src]) if src >= 0 else pick(outputs)
                        set_(values)
                    for i, m, h, _, _, _, step, _ in plan:
                        step(t, (t0 + (k + m) * dt) - t if h is None else h)
                        done[i] += 1
                    for i, _, _, _, _, _, _, get in plan:
                        pending[i] = get()
                else:  # Gauss-Seidel: one after the other, each with the newest outputs
                    for i, m, h, src, pick, set_, step, get in plan:
                        values = inputs[i] = pick(outputs[src]) if src >= 0 else pick(outputs)
                        set_(values)
                        step(t, (t0 + (k + m) * dt) - t if h is None else h)
                        outputs[i] = get()
                        done[i] += 1
            except FmuError as err:
                recorder.record(k, t, seen, inputs)  # the state at this grid point is valid; later ones never came
                blamed = _blamed(err, exchange.names[i])
                if blamed is None:
                    raise
                raise blamed from err
            write(k, t, seen, inputs)
            if progress is not None and not (k + 1) % PROGRESS_EVERY:
                progress(k + 1)
    recorder.n_rows = n_steps
    return n_steps


def _run_general(
    schedule: Schedule,
    exchange: Exchange,
    recorder: Recorder,
    jacobi: bool,
    should_stop: Callable[[], bool] | None,
    progress: Callable[[int], None] | None,
) -> None:
    """Step from the schedule's communication point to the stop time, recording the grid rows."""
    step = exchange.jacobi if jacobi else exchange.gauss_seidel
    due_at, plan, advance, reveal = schedule.due, schedule.plan, schedule.advance, exchange.reveal
    record, published, n_steps = recorder.record, exchange.published, schedule.n_steps
    outputs, inputs = exchange._outputs, exchange._inputs
    while True:
        t, k = schedule.t, schedule.k
        if should_stop is not None and should_stop():
            raise Interrupted(f"stopped at t = {t!r} s")
        due = due_at()
        if jacobi:
            reveal(due)  # the outputs of steps that end now become visible
        seen = outputs.copy()  # outputs at t, before anyone steps
        at_row = t == schedule.row_time(k)
        if at_row and k == n_steps:
            break
        try:
            steps = plan(due, published)
            step(t, steps)
        except FmuError:
            if at_row:  # the state at this grid point is valid; later ones never came
                record(k, t, seen, inputs)
            raise
        advance(steps)
        if at_row:
            record(k, t, seen, inputs)
            if progress is not None and not (k + 1) % PROGRESS_EVERY:
                progress(k + 1)
    record(k, t, seen, inputs)


def simulate(
    instances: Mapping[str, Instance],
    connections: Sequence[Connection],
    *,
    dt: float,
    n_steps: int,
    step_counts: Mapping[str, int],
    order: Sequence[str],
    exchange: str = "gauss-seidel",
    t0: float = 0.0,
    should_stop: Callable[[], bool] | None = None,
    progress: Callable[[int], None] | None = None,
) -> SimulationResult:
    """Run initialised ``instances`` for ``n_steps`` base steps of ``dt`` [s].

    Parameters
    ----------
    instances : mapping
        Instance name to an initialised :class:`FmuInstance`; columns follow this order.
    connections : sequence of Connection
        Output-to-input couplings by name.
    dt : float
        Base step [s].
    n_steps : int
        Number of base steps; every ``n_steps`` must be a multiple of each step count.
    step_counts : mapping
        Instance name to ``n_i >= 1``: it steps every ``n_i`` base steps by ``n_i·dt``.
        An event-driven instance steps where its ``t_next`` says; its count is the
        period at which its events are expected (the fast path checks that).
    order : sequence of str
        Gauss-Seidel order of the instances (every instance once).
    exchange : str
        ``"gauss-seidel"`` or ``"jacobi"``.
    t0 : float
        Start time [s].
    should_stop : callable, optional
        Asked before every communication step; ``True`` raises :class:`Interrupted`
        (a signal handler sets it: an exception raised inside an FMU's Python would
        make the FMU fail fatally instead).
    progress : callable, optional
        Called with the number of base steps done, every :data:`PROGRESS_EVERY` base steps.

    Raises
    ------
    ValueError
        ``exchange`` unknown, ``order`` not every instance once, or a step count not an integer >= 1.
    KeyError
        A connection names a variable that is not a Real output (input) of its instance.
    Interrupted
        ``should_stop`` returned True.
    """
    if exchange not in ("gauss-seidel", "jacobi"):
        raise ValueError(f"exchange = {exchange!r}; choose 'gauss-seidel' or 'jacobi'")
    if sorted(order) != sorted(instances):
        raise ValueError(f"order = {list(order)!r} must name every instance once: {', '.join(instances)}")
    bus = Exchange(instances, connections)
    schedule = Schedule(step_counts, order, bus.clock, dt=dt, n_steps=n_steps, t0=t0)
    recorder = Recorder([(n, bus.output_names[n], bus.input_names[n]) for n in bus.names], n_steps + 1)
    jacobi = exchange == "jacobi"
    status, message, failed = "ok", None, None
    try:
        pattern = schedule.grid_pattern(_MAX_PATTERN)
        if pattern is not None:
            schedule.resume(_run_on_grid(pattern, schedule, bus, recorder, jacobi, should_stop, progress))
        _run_general(schedule, bus, recorder, jacobi, should_stop, progress)
    except FmuError as err:
        failed = err.instance
        status, message = "failed", f"{failed}: {err}"
    integers: dict[str, int] = {}
    for n in bus.names:
        int_names = instances[n].names("output", "Integer")
        try:
            ints = instances[n].get_integers(int_names) if int_names else []
        except FmuError:
            continue  # an instance that failed fatally can no longer be read
        integers.update(zip((f"{n}.{v}" for v in int_names), ints, strict=True))
    steps_done = dict(zip(bus.names, bus.steps_done, strict=True))
    return SimulationResult(recorder.columns, recorder.rows(), status, message, integers, steps_done, failed)
