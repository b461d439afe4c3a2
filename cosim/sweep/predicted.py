"""``cosim sweep --predict``: the linear prediction of each point beside its co-simulation, and where they differ.

A point's prediction (:func:`point_prediction`) is made where the point runs (the worker, also on a
Dask cluster), over the sweep's window (``--window``), or the reference's second period when the
sweep has none (:func:`cosim.predict.config.default_window`).  It fills the columns
:data:`PREDICTED_COLUMNS`: ``predicted.<name>`` for :data:`cosim.predict.config.PREDICTION_NAMES`
and ``predicted.note``: empty, or the one line saying why the point has no prediction (a setting the
linear model does not describe, :class:`cosim.predict.config.NotModelled`; a window outside the
periodic reference).  A point without a prediction is no error of the sweep.

:func:`compare` judges one row against ``--predict-factor`` F: the simulated RMS error
(``error_rms_window`` with a window, else ``error_rms``) and the predicted one agree when their ratio
lies within [1/F, F]; where they do not, it says why when it can tell (:func:`reasons`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

__all__ = [
    "DEFAULT_FACTOR",
    "NOTE",
    "PREDICTED_COLUMNS",
    "Comparison",
    "compare",
    "point_prediction",
    "reasons",
    "simulated_metric",
]

#: The column of the reason a point has no prediction (empty when it has one).
NOTE = "predicted.note"
#: The names of :data:`cosim.predict.config.PREDICTION_NAMES` (written out: this module is imported by every
#: sweep, the prediction, NumPy's and SciPy's linear algebra, only by one with ``--predict``; a test holds them equal).
PREDICTION_NAMES = (
    "error_rms",
    "error_rms_deterministic",
    "error_rms_stochastic",
    "spectral_radius",
    "spectral_radius_per_sample",
    "stable",
    "torque_max",
    "saturates",
    "rate_error_rms",
)
#: The columns ``--predict`` adds to a sweep's table, after the metrics.
PREDICTED_COLUMNS = (*(f"predicted.{name}" for name in PREDICTION_NAMES), NOTE)
#: Columns of truth values (True/False in the table).
BOOLEAN_COLUMNS = frozenset(("predicted.stable", "predicted.saturates"))
#: ``--predict-factor`` when none is given.
DEFAULT_FACTOR = 2.0
QUANTISATION = "quantisation: the encoders'/DAC's rounding is not white noise at this resolution"


def _one_line(text: str) -> str:
    return " ".join(text.split())


def point_prediction(config: Any, window: tuple[float, float] | None) -> dict[str, Any]:
    """The :data:`PREDICTED_COLUMNS` of the point ``config`` (a RunConfig) over ``window`` (None: the default).

    What the prediction cannot describe (a :class:`~cosim.errors.ConfigError`, NotModelled among them)
    is the note, with no numbers; another exception is the note too, named with its type (a defect of
    the prediction must not take the point's co-simulation with it).
    """
    from ..errors import ConfigError
    from ..predict.config import predict_config, prediction_metrics

    empty: dict[str, Any] = dict.fromkeys(PREDICTED_COLUMNS)
    try:
        numbers = prediction_metrics(predict_config(config, window))
    except ConfigError as err:
        return {**empty, NOTE: _one_line(str(err))}
    except Exception as err:  # said in the note, one line
        return {**empty, NOTE: _one_line(f"the prediction failed: {type(err).__name__}: {err}")}
    return {**empty, **{f"predicted.{name}": value for name, value in numbers.items()}, NOTE: ""}


def simulated_metric(window: bool) -> str:
    """The simulated metric the prediction is compared with: ``error_rms_window`` with a window, else ``error_rms``."""
    return "error_rms_window" if window else "error_rms"


def _number(value: Any) -> float | None:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        return None
    return float(value)


def reasons(row: Mapping[str, Any], settings: Mapping[str, Any] | None) -> list[str]:
    """Why simulation and prediction may differ at this row, as far as the row and its settings tell.

    ``settings``: the point's controller parameters (``encoder_counts``, ``dac_bits``, ``feedback``),
    or None when unknown.
    """
    out: list[str] = []
    fraction = _number(row.get("saturation_fraction"))
    if fraction is not None and fraction > 0.0:
        out.append(f"the run saturated {fraction:.1%} of its samples")
    if row.get("predicted.saturates") is True:
        out.append("the linear loop's torques reach u_max (predicted.saturates)")
    if row.get("predicted.stable") is False:
        out.append("the linear loop is unstable")
    if settings is not None:
        counts = settings.get("encoder_counts") or 0
        odometry = settings.get("feedback", "odometry") == "odometry"
        if (counts and odometry) or settings.get("dac_bits"):
            out.append(QUANTISATION)
    note = row.get(NOTE)
    if note:
        out.append(str(note))
    return out


@dataclass(frozen=True)
class Comparison:
    """One row judged: ``kind`` is ``agrees``, ``differs``, ``no prediction`` or ``not compared``."""

    kind: str
    simulated: float | None
    predicted: float | None
    ratio: float | None
    why: tuple[str, ...] = ()


def compare(row: Mapping[str, Any], metric: str, factor: float, settings: Mapping[str, Any] | None) -> Comparison:
    """Judge ``row``: simulated ``metric`` against ``predicted.error_rms`` within ``factor`` (> 1).

    ``not compared``: the point did not finish (``status`` other than ok) or has no simulated value;
    ``no prediction``: it has a note and no number; ``differs``: the ratio simulated/predicted lies
    outside [1/factor, factor] (a zero against a non-zero counts as outside).
    """
    simulated, predicted = _number(row.get(metric)), _number(row.get("predicted.error_rms"))
    if row.get("status") != "ok" or simulated is None:
        return Comparison("not compared", simulated, predicted, None)
    if predicted is None:
        note = str(row.get(NOTE) or "")  # first: why there is no prediction; then what else the row tells
        others = [why for why in reasons(row, settings) if why != note]
        return Comparison("no prediction", simulated, None, None, tuple(filter(None, [note, *others])))
    if simulated == predicted:
        return Comparison("agrees", simulated, predicted, 1.0)
    ratio = math.inf if predicted == 0.0 else simulated / predicted
    if 1.0 / factor <= ratio <= factor:
        return Comparison("agrees", simulated, predicted, ratio)
    return Comparison("differs", simulated, predicted, ratio, tuple(reasons(row, settings)))
