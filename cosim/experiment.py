"""One run of the MK system as a plain function: configuration in, results in memory out.

:func:`run` keeps no state between calls and frees everything it opens (FMU
instances, their extracted files, the ``sys.path`` entries pythonfmu adds), so
a sweep or a Dask worker can call it many times in one process.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .build import built_module, ensure_fmus
from .config import RunConfig, check_value
from .errors import ConfigError
from .fmu import ExtractedFmu, FmuError, FmuInstance
from .master import SimulationResult, simulate

__all__ = ["RunResult", "run"]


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


def _initialize(inst: FmuInstance, values: Mapping[str, float | int], stop_time: float) -> None:
    """Set ``values`` and initialise; a parameter the FMU does not have, or rejects, is a ConfigError."""
    params = {v.name: v for v in inst.variables.values() if v.causality == "parameter"}
    for name, value in values.items():
        var = params.get(name)
        if var is None:  # an FMU other than the one the system declares
            raise ConfigError(
                f"{inst.name}.{name} is not a parameter of {inst.model_name}; valid: {', '.join(params)}",
                instance=inst.name,
                parameter=name,
                value=value,
                reason="not a parameter",
            )
        check_value(inst.name, name, var.type, value)
    try:
        inst.initialize(values, 0.0, stop_time)
    except FmuError as err:
        rejected = inst.rejection()  # which parameter, as the FMU said it (log category parameter:<name>)
        if rejected is None or rejected[0] not in params:
            raise ConfigError(f"{inst.name}: {err}", instance=inst.name, reason=str(err)) from None
        name, text = rejected
        given = values[name] if name in values else _start(params[name].start)
        # the FMU's sentence names the parameter and its value first ("mc = -7.0 is not allowed: ..."): the
        # reason is what follows (the parameter itself came as data, in the log category)
        head, sep, why = text.partition(" is not allowed: ")
        reason = why if sep and head.startswith(f"{name} = ") else text
        raise ConfigError(
            f"{inst.name}.{text}", instance=inst.name, parameter=name, value=given, reason=reason
        ) from None


def _start(text: str | None) -> float | int | None:
    """A start value of the model description as a number (``None`` if it has none)."""
    if text is None:
        return None
    number = float(text)
    return int(number) if number.is_integer() and "." not in text and "e" not in text.lower() else number


def _source(fmu: Path | ExtractedFmu) -> tuple[str, str]:
    """The FMU's path and the entry module built into it, as ``metrics.json`` names them."""
    if isinstance(fmu, ExtractedFmu):
        return fmu.shown_path, fmu.module or ""
    return str(fmu), built_module(fmu) or ""


def run(
    config: RunConfig,
    fmus: Mapping[str, Path | ExtractedFmu] | None = None,
    should_stop: Callable[[], bool] | None = None,
    progress: Callable[[int], None] | None = None,
) -> RunResult:
    """Co-simulate the system of ``config`` (default: the MK plant and controller) as it says.

    Parameters
    ----------
    config : RunConfig
        Steps, stop time, parameters, exchange order and the system.
    fmus : mapping, optional
        Component name to its ``.fmu`` (``{"plant": path, "controller": path}``), or to the
        FMU extracted already (:class:`cosim.fmu.ExtractedFmu`: a sweep worker's, reused for
        many runs and left as it is); default: this installation's FMUs, built first if
        missing or stale.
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
    if not isinstance(config, RunConfig):
        raise ConfigError(f"config = {config!r:.80} is not a RunConfig", parameter="config", value=config)
    system = config.system
    paths: dict[str, Path | ExtractedFmu] = dict(ensure_fmus()) if fmus is None else dict(fmus)
    missing = [name for name in system.names if name not in paths]
    if missing:
        raise ConfigError(
            f"fmus has no FMU for {', '.join(missing)}; give one for each of: {', '.join(system.names)}",
            instance=missing[0],
            parameter="fmus",
            reason="no FMU given",
        )
    stop = config.resolved_stop_time
    with ExitStack() as stack:
        instances = {}
        for name in system.names:  # column order of the results
            instances[name] = stack.enter_context(FmuInstance(paths[name], name))
        for name, inst in instances.items():
            _initialize(inst, config.instance_parameters(name), stop)
        sim = simulate(
            instances,
            system.connections,
            dt=config.dt,
            n_steps=config.n_steps,
            step_counts=config.step_counts,
            order=system.order,
            exchange=config.exchange,
            should_stop=should_stop,
            progress=progress,
        )
        used = {}
        for name, inst in instances.items():
            path, module = _source(paths[name])
            used[name] = {"path": path, "guid": inst.guid, "model": inst.model_name, "module": module}
    metrics = system.rules.metrics(sim, config.values())
    return RunResult(config, sim, metrics, used)
