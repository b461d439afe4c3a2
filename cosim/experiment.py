"""One run of the MK system as a plain function: configuration in, results in memory out.

:func:`run` keeps no state between calls and frees everything it opens (FMU
instances, their extracted files, the ``sys.path`` entries pythonfmu adds), so
a sweep or a Dask worker can call it many times in one process.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Callable, Mapping
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .build import built_module, ensure_fmus
from .config import INSTANCES, ConfigError, RunConfig
from .fmu import FmuError, FmuInstance
from .master import Connection, SimulationResult, simulate
from .metrics import run_metrics

__all__ = ["CONNECTIONS", "RunResult", "run"]

#: True-state feedback: the plant's pose and velocities to the controller, torques back.
CONNECTIONS = tuple(
    [Connection(f"plant.{v}", f"controller.{v}") for v in ("x", "y", "theta", "eta1", "eta2", "phi1", "phi2")]
    + [Connection(f"controller.{u}", f"plant.{u}") for u in ("u1", "u2")]
)


@dataclass
class RunResult:
    """A finished (or failed) run: its configuration, rows, metrics and the FMUs it used."""

    config: RunConfig
    simulation: SimulationResult
    metrics: dict[str, Any]
    fmus: dict[str, dict[str, str]]

    @property
    def ok(self) -> bool:
        return self.simulation.status == "ok"


def _shown(value: object) -> str:
    """``repr(value)``, but a huge integer by its size (``repr(10**5000)`` raises ValueError)."""
    if isinstance(value, int) and abs(value).bit_length() > 128:
        digits = int(abs(value).bit_length() * math.log10(2)) + 1
        return f"{'-' if value < 0 else ''}(an integer of about {digits} digits)"
    return repr(value)


def _as_integer(value: object) -> int | None:
    """``value`` as an int if it is an integer (``8`` or ``8.0``), else None (``8.5``, nan, inf, text)."""
    if isinstance(value, float):
        return int(value) if value.is_integer() else None
    try:
        return operator.index(value)  # type: ignore[arg-type]
    except TypeError:
        return None


def _check_value(inst: FmuInstance, name: str, type_: str, value: object) -> None:
    """ConfigError unless ``value`` is a number the FMI type can carry (what the FMU then checks is its own)."""
    if type_ == "Integer":
        number = _as_integer(value)
        if number is None:
            raise ConfigError(f"{inst.name}.{name} = {_shown(value)} is not allowed: it must be an integer")
        if not -(2**31) <= number < 2**31:
            raise ConfigError(f"{inst.name}.{name} = {_shown(value)} is not allowed: it must fit a 32-bit integer")
        return
    try:
        if isinstance(value, (str, bytes)):
            raise TypeError
        float(value)  # type: ignore[arg-type]
    except (OverflowError, TypeError, ValueError):  # 10**400 has no float
        raise ConfigError(
            f"{inst.name}.{name} = {_shown(value)} is not allowed: it must be a number in the float range"
        ) from None


def _initialize(inst: FmuInstance, values: Mapping[str, float | int], stop_time: float) -> None:
    params = {v.name: v for v in inst.variables.values() if v.causality == "parameter"}
    for name, value in values.items():
        var = params.get(name)
        if var is None:
            raise ConfigError(f"{inst.name}.{name} is not a parameter of {inst.model_name}; valid: {', '.join(params)}")
        _check_value(inst, name, var.type, value)
    try:
        inst.initialize(values, 0.0, stop_time)
    except FmuError as err:
        text = str(err)
        first = text.split(" ", 1)[0]
        raise ConfigError(f"{inst.name}.{text}" if first in params else f"{inst.name}: {text}") from None


def _parameters(config: RunConfig, instance: str) -> dict[str, float | int]:
    """The parameters set on ``instance``: the controller's sampling period is its step."""
    values = dict(config.parameters.get(instance, {}))
    if instance == "controller":
        if "Ts" in values:
            raise ConfigError("controller.Ts is the controller's step: give it as --step controller=SECONDS")
        values["Ts"] = config.step_counts["controller"] * config.dt
    return values


def run(
    config: RunConfig,
    fmus: Mapping[str, Path] | None = None,
    should_stop: Callable[[], bool] | None = None,
    progress: Callable[[int], None] | None = None,
) -> RunResult:
    """Co-simulate plant and controller as ``config`` says.

    Parameters
    ----------
    config : RunConfig
        Steps, stop time, parameters and exchange order.
    fmus : mapping, optional
        ``{"plant": path, "controller": path}``; default: this checkout's FMUs,
        built first if missing or stale.
    should_stop : callable, optional
        Asked before every communication step; ``True`` raises
        :class:`cosim.master.Interrupted` (for signal handlers and cancellation).
    progress : callable, optional
        Called with the number of base steps done, now and then (see :func:`cosim.master.simulate`).

    Raises
    ------
    ConfigError
        A parameter that is unknown or that an FMU rejects; nothing has run.
    """
    paths = ensure_fmus() if fmus is None else dict(fmus)
    stop = config.resolved_stop_time
    with ExitStack() as stack:
        instances = {}
        for name in ("plant", "controller"):  # column order of the results
            instances[name] = stack.enter_context(FmuInstance(paths[name], name))
        for name, inst in instances.items():
            _initialize(inst, _parameters(config, name), stop)
        e, delta = instances["controller"].real_port(["e", "delta"]).get()
        sim = simulate(
            instances,
            CONNECTIONS,
            dt=config.dt,
            n_steps=config.n_steps,
            step_counts=config.step_counts,
            order=INSTANCES,
            exchange=config.exchange,
            should_stop=should_stop,
            progress=progress,
        )
        used = {
            name: {
                "path": str(paths[name]),
                "guid": inst.guid,
                "model": inst.model_name,
                "module": built_module(paths[name]) or "",
            }
            for name, inst in instances.items()
        }
    metrics = run_metrics(sim, config.trajectory, e, delta)
    return RunResult(config, sim, metrics, used)
