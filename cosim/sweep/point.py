"""What the parts of a sweep hand each other: a point to run, and its result.

A :class:`PointTask` is plain data (it is pickled to a worker process, or to a Dask
worker on another machine); so is a :class:`PointResult`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

__all__ = ["STATUSES", "PointResult", "PointTask", "flatten"]

#: ``ok``: the run finished; ``failed``: the simulation failed (diverged, an FMU error during a step);
#: ``rejected``: the configuration was refused before the first step (an FMU rejected a parameter);
#: ``crashed``: the worker process died (a segfault, an abort); ``timeout``: it ran past ``--point-timeout``.
STATUSES = ("ok", "failed", "rejected", "crashed", "timeout")


@dataclass(frozen=True)
class PointTask:
    """One point to run.

    ``config`` is :meth:`cosim.config.RunConfig.to_dict` of the point (the MK system);
    ``keep`` asks for the run's ``results.csv`` and ``metrics.json`` back as bytes.
    """

    index: int
    config: dict[str, Any]
    keep: bool = False
    #: ``(start, stop)`` [s] of the metric ``error_rms_window`` (:func:`cosim.mk_metrics.window_rms`), or None
    window: tuple[float, float] | None = None
    #: also the linear prediction of the point (``cosim sweep --predict``: :mod:`cosim.sweep.predicted`)
    predict: bool = False


@dataclass
class PointResult:
    """What came back for one point.

    ``metrics`` are the run's numeric metrics flattened to one level
    (``communication_steps.plant``), ``None`` where a metric has no value; empty
    unless the run started; with ``task.predict`` also the columns
    :data:`cosim.sweep.predicted.PREDICTED_COLUMNS` (``predicted.note`` a text, two truth values).
    ``files`` holds ``results.csv`` and ``metrics.json``
    (bytes) when the task asked to keep them and the run produced them.
    ``wall_time`` [s] is the point's time in the worker (or until it was abandoned).
    """

    index: int
    status: str
    reason: str = ""
    metrics: dict[str, float | int | str | None] = field(default_factory=dict)
    wall_time: float = 0.0
    files: dict[str, bytes] = field(default_factory=dict)


def flatten(metrics: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested metrics as one level, ``{"a": {"b": 1}}`` as ``{"a.b": 1}`` (text values, e.g. ``status``, kept)."""
    flat: dict[str, Any] = {}
    for key, value in metrics.items():
        if isinstance(value, dict):
            flat.update(flatten(value, f"{prefix}{key}."))
        else:
            flat[f"{prefix}{key}"] = value
    return flat
