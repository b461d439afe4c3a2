"""A fixed-step, multi-rate co-simulation master over :class:`cosim.fmu.FmuInstance`.

Time is ``t_k = t0 + k·dt`` from an integer counter.  Instance ``i`` steps at
every ``n_i``-th base step with step size ``n_i·dt``.

Data exchange at a communication point ``t_k``:

* **Gauss-Seidel** (default): due instances step one after the other in the
  given order; each reads the newest outputs of its sources just before it
  steps.  With the controller first, its torque computed from samples at
  ``t_k`` acts on the plant over ``[t_k, t_k + Ts)``: no hidden delay.
  An output is visible to every instance from the moment its step is done:
  right for a sampled controller's held torque; a plant that steps slower than
  its consumers would show them the state at the end of its current step, so
  give such a plant Jacobi exchange or the consumers' step.
* **Jacobi**: every due instance reads the outputs as they were at ``t_k``,
  then all step; the outputs of a step ``[t_k, t_k + h)`` become visible at
  ``t_k + h``.  The plant then receives the torque computed one controller
  sample earlier: one sample of delay.

Recording, one row per base step from ``t0`` to the stop time: an *output*
column holds the output as the master sees it at ``t_k`` (after the
instance's step that ended at or before ``t_k``); an *input* column holds the
value applied over the step that starts at ``t_k`` (the final row repeats the
last applied value).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from .fmu import FmuError, FmuInstance, RealPort

__all__ = ["Connection", "SimulationResult", "simulate"]


@dataclass(frozen=True)
class Connection:
    """``source`` output feeds ``target`` input; both ``"instance.variable"``."""

    source: str
    target: str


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
    schedule = [(n, step_counts[n], step_counts[n] * dt) for n in order]
    step = {n: instances[n].stepper() for n in names}
    gauss_seidel = exchange == "gauss-seidel"
    columns = ["time"]
    for n in names:
        columns += [f"{n}.{v}" for v in out_names[n]] + [f"{n}.{v}" for v in in_names[n]]
    rows: list[list[float]] = []
    steps_done = dict.fromkeys(names, 0)
    status, message = "ok", None
    pending: dict[str, list[float]] = {}  # Jacobi: outputs of steps not yet ended

    def row(t: float, seen: Mapping[str, list[float]]) -> list[float]:
        r = [t]
        for n in names:
            r += seen[n]
            r += inputs[n]
        return r

    k = 0
    try:
        for k in range(n_steps):
            t = t0 + k * dt
            due = [(n, h) for n, every, h in schedule if k % every == 0]
            for n, _ in due:  # Jacobi: the outputs of steps that end at t_k become visible
                if n in pending:
                    outputs[n] = pending.pop(n)
            seen = dict(outputs)  # outputs at t_k, before anyone steps
            if gauss_seidel:
                for n, h in due:
                    values = inputs[n]
                    for j, src, i in feeds[n]:
                        values[j] = outputs[src][i]
                    in_port[n].set(values)
                    step[n](t, h)
                    outputs[n] = out_port[n].get()
                    steps_done[n] += 1
            else:
                for n, _ in due:
                    values = inputs[n]
                    for j, src, i in feeds[n]:
                        values[j] = seen[src][i]
                    in_port[n].set(values)
                for n, h in due:
                    step[n](t, h)
                    steps_done[n] += 1
                for n, _ in due:
                    pending[n] = out_port[n].get()
            rows.append(row(t, seen))
        k = n_steps
        outputs.update(pending)
    except FmuError as err:
        status, message = "failed", f"{n}: {err}"
        rows.append(row(t0 + k * dt, seen))
    else:
        rows.append(row(t0 + n_steps * dt, outputs))
    integers: dict[str, int] = {}
    for n in names:
        int_names = instances[n].names("output", "Integer")
        try:
            ints = instances[n].get_integers(int_names) if int_names else []
        except FmuError:
            continue  # an instance that failed fatally can no longer be read
        integers.update(zip((f"{n}.{v}" for v in int_names), ints, strict=True))
    return SimulationResult(columns, np.array(rows), status, message, integers, steps_done)
