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
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from .fmu import FmuError, FmuInstance, RealPort
from .system import Connection  # re-exported: the master's callers name connections with it

__all__ = ["PROGRESS_EVERY", "Connection", "Interrupted", "SimulationResult", "simulate"]

#: Base steps between two calls of :func:`simulate`'s ``progress`` callback.
PROGRESS_EVERY = 1000


class Interrupted(Exception):
    """The ``should_stop`` callback of :func:`simulate` asked to stop; nothing is returned."""


@dataclass
class SimulationResult:
    """Rows recorded by :func:`simulate`.

    ``data[:, 0]`` is time [s]; ``columns`` names every column.  ``status`` is
    ``"ok"`` or ``"failed"`` (then ``message`` says why and the rows end at the
    last communication point reached).
    """

    columns: list[str]
    data: np.ndarray
    status: str = "ok"
    message: str | None = None
    integers: dict[str, int] = field(default_factory=dict)
    n_instance_steps: dict[str, int] = field(default_factory=dict)

    def column(self, name: str) -> np.ndarray:
        """The column ``name`` (e.g. ``"plant.x"``)."""
        return self.data[:, self.columns.index(name)]


def _split(qualified: str) -> tuple[str, str]:
    instance, _, variable = qualified.partition(".")
    return instance, variable


def simulate(
    instances: Mapping[str, FmuInstance],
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
    order : sequence of str
        Gauss-Seidel order of the instances.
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
    """
    if exchange not in ("gauss-seidel", "jacobi"):
        raise ValueError(f"exchange = {exchange!r}; choose 'gauss-seidel' or 'jacobi'")
    names = list(instances)
    out_names = {n: instances[n].names("output") for n in names}
    in_names = {n: instances[n].names("input") for n in names}
    out_port: dict[str, RealPort] = {n: instances[n].real_port(out_names[n]) for n in names}
    in_port: dict[str, RealPort] = {n: instances[n].real_port(in_names[n]) for n in names}
    outputs = {n: out_port[n].get() for n in names}
    inputs = {n: in_port[n].get() for n in names}  # start values of unconnected inputs stay
    feeds: dict[str, list[tuple[int, str, int]]] = {n: [] for n in names}
    for c in connections:
        src, src_var = _split(c.source)
        dst, dst_var = _split(c.target)
        for inst, var, kind, table in (
            (src, src_var, "output", out_names),
            (dst, dst_var, "input", in_names),
        ):
            if inst not in instances or var not in table[inst]:
                raise KeyError(f"connection {c.source} -> {c.target}: {inst}.{var} is not a Real {kind}")
        feeds[dst].append((in_names[dst].index(dst_var), src, out_names[src].index(src_var)))
    step = {n: instances[n].stepper() for n in names}
    # Event-driven instances publish the end of the step they need next as output ``t_next``.
    clock = {n: out_names[n].index("t_next") for n in names if "t_next" in out_names[n]}
    gauss_seidel = exchange == "gauss-seidel"
    columns = ["time"]
    for n in names:
        columns += [f"{n}.{v}" for v in out_names[n]] + [f"{n}.{v}" for v in in_names[n]]
    data = np.empty((n_steps + 1, len(columns)))  # one row per grid point, filled as they come
    n_rows = 0
    steps_done = dict.fromkeys(names, 0)
    status, message = "ok", None
    pending: dict[str, list[float]] = {}  # Jacobi: outputs of steps not yet ended
    t_stop = t0 + n_steps * dt
    end = dict.fromkeys(names, t0)  # where each instance's current step ends
    # grid instances: the grid index where the current own step ends, its time, and its start time
    own = {n: step_counts[n] for n in names if n not in clock}
    own_end = {n: t0 + own[n] * dt for n in own}
    own_start = dict.fromkeys(own, t0)

    def snap(t: float) -> float:
        """An event time within round-off of a grid point is that grid point (ideal = periodic)."""
        g = t0 + round((t - t0) / dt) * dt
        return g if abs(g - t) <= 1e-9 * dt else t

    def row(t: float, seen: Mapping[str, list[float]]) -> list[float]:
        r = [t]
        for n in names:
            r += seen[n]
            r += inputs[n]
        return r

    def plan(due: list[str], t: float) -> dict[str, tuple[float, float]]:
        """(step size, end) of each due instance; grid steps are cut at the events of the others."""
        out = {}
        for n in due:
            if n in clock:
                t_next = snap(outputs[n][clock[n]])
                if not t_next > t:
                    raise FmuError(f"asks for its next step to end at t = {t_next!r} s, not after t = {t!r} s")
                t_next = min(t_next, t_stop)
                out[n] = (t_next - t, t_next)
        events = [e for e in (out[n][1] if n in out else end[n] for n in clock) if e > t]
        for n in due:
            if n in clock:
                continue
            target = own_end[n]
            cut = min(target, *events) if events else target
            whole = cut == target and t == own_start[n]
            out[n] = (step_counts[n] * dt if whole else cut - t, cut)
        return out

    k, t, n, seen = 0, t0, names[0], dict(outputs)
    next_row = t0  # time of grid point k
    try:
        while True:
            if should_stop is not None and should_stop():
                raise Interrupted(f"stopped at t = {t!r} s")
            due = [n for n in order if end[n] == t]
            for n in due:  # Jacobi: the outputs of steps that end now become visible
                if n in pending:
                    outputs[n] = pending.pop(n)
            seen = dict(outputs)  # outputs at t, before anyone steps
            at_grid = t == next_row
            if at_grid and k == n_steps:
                break
            steps = plan(due, t)
            if gauss_seidel:
                for n in due:
                    values = inputs[n]
                    for j, src, i in feeds[n]:
                        values[j] = outputs[src][i]
                    in_port[n].set(values)
                    step[n](t, steps[n][0])
                    outputs[n] = out_port[n].get()
                    steps_done[n] += 1
            else:
                for n in due:
                    values = inputs[n]
                    for j, src, i in feeds[n]:
                        values[j] = seen[src][i]
                    in_port[n].set(values)
                for n in due:
                    step[n](t, steps[n][0])
                    steps_done[n] += 1
                for n in due:
                    pending[n] = out_port[n].get()
            for n in due:
                end[n] = steps[n][1]
                if n in own and end[n] == own_end[n]:
                    own_start[n] = own_end[n]
                    own[n] += step_counts[n]
                    own_end[n] = t0 + own[n] * dt
            if at_grid:
                data[n_rows] = row(t, seen)
                n_rows += 1
                k += 1
                next_row = t0 + k * dt
                if progress is not None and not k % PROGRESS_EVERY:
                    progress(k)
            t = min(next_row, *end.values())
        data[n_rows] = row(t, seen)
        n_rows += 1
    except FmuError as err:
        status, message = "failed", f"{n}: {err}"
        if t == next_row:  # the state at this grid point is valid; later ones never came
            data[n_rows] = row(t, seen)
            n_rows += 1
    integers: dict[str, int] = {}
    for n in names:
        int_names = instances[n].names("output", "Integer")
        try:
            ints = instances[n].get_integers(int_names) if int_names else []
        except FmuError:
            continue  # an instance that failed fatally can no longer be read
        integers.update(zip((f"{n}.{v}" for v in int_names), ints, strict=True))
    kept = data if n_rows == len(data) else data[:n_rows].copy()  # a failed run: free the rest
    return SimulationResult(columns, kept, status, message, integers, steps_done)
