"""The figures of a sweep: a metric against its axes, a heat map, and for random draws a histogram and indices.

:func:`build_figures` draws them as :class:`matplotlib.figure.Figure` objects on Agg canvases of their
own (no pyplot); :func:`draw_figures` writes them as PNG.  Which figures:

- **Grid and zip axes** (those that take two or more values in the rows): the metric against the first
  numeric one (or the first, if none is numeric: its values are then categories), one line per value of
  the next axis that does not vary with it (zip axes that vary together count once, and are named in
  the title).  The axes after those two make one figure per combination of their values (no facets:
  several small figures read better in a CI summary than one crowded one).  When there are two such
  axes, a heat map of the metric over them as well, one per combination likewise.  No axis that
  varies: the metric per point.
- **Random axes**: a histogram of the metric over all points (a line per value of the first grid axis
  that varies, if one does), the metric against each sampled parameter (one panel each), and, when
  ``sensitivity`` is given (SALib's Sobol' ``S1``/``ST`` or Morris ``mu_star``/``sigma``), a bar chart
  of the indices.

With ``--predict`` (rows that have ``predicted.error_rms``), a line plot of ``error_rms_window`` or
``error_rms`` also draws the predicted RMS error (:mod:`.predicted`) as a dashed line of the same
colour beside each simulated one, labelled ``predicted``, at every point that has a prediction
(whatever its status: the prediction of a point that diverged says whether the linear loop is
stable); the metric against the random parameters draws it as open markers of the same colour.

Log scales: x where the axis says ``log`` or its values are log-spaced (:func:`.axes.log_spaced`); y
where the values drawn are all positive and span more than two decades.

A point that did not finish or has no value of the metric is never dropped: on a line plot or a
scatter it is a red × at its axis value (at its value when it has one, the value of the part that
ran; on the top edge when it has none), labelled in the legend with the count and the statuses; in a
heat map its cell is hatched red and names its status; in a histogram, which has no place for it,
the legend names how many there are.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import LogNorm, Normalize
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch, Rectangle

from .axes import Axis, is_number, log_spaced

__all__ = ["DPI", "FAILED_COLOUR", "build_figures", "draw_figures"]

#: Resolution of the PNGs [dots per inch].
DPI = 100
#: The colour of a point that failed.
FAILED_COLOUR = "C3"
_FIGSIZE = (7.0, 4.4)
_STYLE: dict[Any, Any] = {  # as cosim.plots: no TeX or mathtext from a user's matplotlibrc
    "text.usetex": False,
    "axes.formatter.use_mathtext": False,
    "axes.unicode_minus": True,
    "font.family": ["DejaVu Sans"],
    "font.size": 9.0,
    "legend.fontsize": 8.0,
    "axes.titlesize": 9.5,
}
_DECADES = 2.0  # a positive metric spanning more than this many decades gets a log y axis
_CELL_TEXT = 64  # heat maps with at most this many cells write each cell's value in it
_METHODS = {"sobol": "Sobol'", "morris": "Morris"}
_NAMED = 3  # a legend names the failed points when there are at most this many
_GROUPS = 8  # most lines a histogram draws by the values of a grid axis
#: The metrics beside which the prediction is drawn, and its column.
PREDICTED_BESIDE = ("error_rms_window", "error_rms")
PREDICTED = "predicted.error_rms"


def draw_figures(
    rows: Sequence[Mapping[str, Any]],
    axes: Sequence[Axis],
    metric: str,
    out_dir: Path,
    sensitivity: Mapping[str, Any] | None = None,
) -> list[Path]:
    """Write the figures of ``metric`` (see the module's documentation) to ``out_dir`` as PNG; their paths.

    Parameters
    ----------
    rows : sequence of mapping
        The table's rows: inputs, ``status``, ``reason`` and metrics (None where a point has no value).
    axes : sequence of Axis
        The study's axes, in the study's order.
    metric : str
        The metric to draw (a column of the rows).
    out_dir : Path
        The folder to write to (made if missing).
    sensitivity : mapping, optional
        Sensitivity indices: ``parameters`` and either ``S1``, ``ST`` (optional ``S1_conf``, ``ST_conf``)
        or ``mu_star``, ``sigma`` (optional ``mu_star_conf``), None where an index has no value;
        ``method`` and ``metric`` name them (``metric`` defaults to ``metric``).  Indices that say
        ``unavailable`` (:func:`cosim.sweep.sampling.indices`) draw no figure.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for stem, fig in build_figures(rows, axes, metric, sensitivity):
        path = out_dir / f"{stem}.png"
        FigureCanvasAgg(fig)
        with matplotlib.rc_context(_STYLE):
            fig.savefig(path, format="png", dpi=DPI)
        paths.append(path)
    return paths


def build_figures(
    rows: Sequence[Mapping[str, Any]],
    axes: Sequence[Axis],
    metric: str,
    sensitivity: Mapping[str, Any] | None = None,
) -> list[tuple[str, Figure]]:
    """The figures of :func:`draw_figures`, each with the stem of its file name."""
    with matplotlib.rc_context(_STYLE):
        return _build(rows, axes, metric, sensitivity)


def _build(
    rows: Sequence[Mapping[str, Any]], axes: Sequence[Axis], metric: str, sensitivity: Mapping[str, Any] | None
) -> list[tuple[str, Figure]]:
    random_axes = [axis for axis in axes if axis.kind == "random"]
    varying = [axis for axis in axes if axis.kind != "random" and len(_levels(axis, rows)) > 1]
    figures: list[tuple[str, Figure]] = []
    m = _slug(metric)
    if random_axes:
        group = varying[0] if varying and len(_levels(varying[0], rows)) <= _GROUPS else None
        figures.append((f"{m}-histogram", _histogram(rows, metric, group)))
        figures.append((f"{m}-scatter", _scatter(rows, random_axes, metric, group)))
    else:
        figures += _grid_figures(rows, varying, metric)
    if sensitivity is not None and "unavailable" not in sensitivity:
        method = str(sensitivity.get("method") or ("sobol" if "S1" in sensitivity else "morris"))
        of = str(sensitivity.get("metric") or metric)
        figures.append((f"sensitivity-{_slug(method)}-{_slug(of)}", _sensitivity(sensitivity, method, of)))
    return figures


# ---------------------------------------------------------------------------------------------- the data


def _value(row: Mapping[str, Any], metric: str) -> float | None:
    """The row's ``metric`` as a float, or None (missing, None, not finite, not a number)."""
    value = row.get(metric)
    return float(value) if is_number(value) and math.isfinite(value) else None


def _finished(row: Mapping[str, Any]) -> bool:
    return row.get("status", "ok") == "ok"


def _levels(axis: Axis, rows: Sequence[Mapping[str, Any]]) -> list[Any]:
    """The values of ``axis`` that the rows take: in the axis' order, then any others in the rows' order."""
    seen = [row.get(axis.name) for row in rows]
    levels = [v for v in dict.fromkeys(axis.values) if v in seen]  # a zipped axis may repeat a value
    levels += [v for v in dict.fromkeys(seen) if v not in levels and v is not None]
    return levels


def _numeric(levels: Sequence[Any]) -> bool:
    return bool(levels) and all(is_number(v) for v in levels)


def _determines(rows: Sequence[Mapping[str, Any]], a: Axis, b: Axis) -> bool:
    """Whether the value of ``a`` fixes that of ``b`` in every row (zip axes that vary together)."""
    seen: dict[Any, Any] = {}
    for row in rows:
        key, value = row.get(a.name), row.get(b.name)
        if seen.setdefault(key, value) != value:
            return False
    return True


def _label(value: Any) -> str:
    text = f"{value:g}" if is_number(value) else str(value)
    return text.replace("$", r"\$")


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", text).strip("_") or "x"


def _failed_label(rows: Sequence[Mapping[str, Any]], what: str) -> str:
    """``no value: 2 points (crashed, timeout)``, naming the points when there are three at most."""
    statuses = ", ".join(dict.fromkeys(str(row.get("status", "")) for row in rows))
    if len(rows) <= _NAMED:
        names = "; ".join(str(row.get("name", row.get("point"))) for row in rows)
        return f"{what}: {names} ({statuses})"
    return f"{what}: {len(rows)} points ({statuses})"


def _log_y(values: Sequence[float]) -> bool:
    """Whether ``values`` want a log axis: all positive, spanning more than :data:`_DECADES` decades."""
    return bool(values) and min(values) > 0 and math.log10(max(values) / min(values)) > _DECADES


def _new_figure(size: tuple[float, float] = _FIGSIZE) -> Figure:
    fig = Figure(figsize=size, dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


# ------------------------------------------------------------------------------------ grid and zip axes


def _grid_figures(rows: Sequence[Mapping[str, Any]], varying: list[Axis], metric: str) -> list[tuple[str, Figure]]:
    m = _slug(metric)
    if not varying:
        names = tuple(str(row.get("name", row.get("point"))) for row in rows)
        by_point = Axis("name", names or ("",))
        return [(f"{m}-by-point", _lines(rows, by_point, None, metric, [], ""))]
    numeric = [axis for axis in varying if _numeric(_levels(axis, rows))]
    x = numeric[0] if numeric else varying[0]
    along = [axis for axis in varying if axis is not x and _determines(rows, x, axis)]
    others = [axis for axis in varying if axis is not x and axis not in along]
    line = others[0] if others else None
    if line is not None and line.kind == "zip":  # its zipped partners too: a line per combination of the group
        group = [line, *(axis for axis in others[1:] if axis.kind == "zip")]
        if len(group) > 1:
            rows, line = _compound(rows, group)
            others = [line, *(axis for axis in others if axis not in group)]
    rest = [axis for axis in others[1:] if not (line is not None and _determines(rows, line, axis))]
    combos = list(dict.fromkeys(tuple(row.get(axis.name) for axis in rest) for row in rows))
    figures = []
    for k, combo in enumerate(combos):
        subset = [row for row in rows if tuple(row.get(axis.name) for axis in rest) == combo]
        fixed = ", ".join(f"{axis.name} = {_label(v)}" for axis, v in zip(rest, combo, strict=True))
        suffix = f"-{k + 1}" if len(combos) > 1 else ""
        stem = f"{m}-vs-{_slug(x.name)}" + (f"-by-{_slug(line.name)}" if line else "")
        figures.append((stem + suffix, _lines(subset, x, line, metric, along, fixed)))
        if line is not None:
            figures.append(
                (f"{m}-map-{_slug(x.name)}-{_slug(line.name)}{suffix}", _heatmap(subset, x, line, metric, fixed))
            )
    return figures


def _compound(rows: Sequence[Mapping[str, Any]], group: Sequence[Axis]) -> tuple[list[dict[str, Any]], Axis]:
    """Rows with one more column, the values of the zipped axes ``group`` together, and the axis of it."""
    name = ", ".join(axis.name for axis in group)
    joined = [{**row, name: ", ".join(_label(row.get(axis.name)) for axis in group)} for row in rows]
    levels = tuple(dict.fromkeys(row[name] for row in joined))
    return joined, Axis(name, levels, kind="zip")


def _positions(axis: Axis, levels: list[Any]) -> tuple[bool, dict[Any, float]]:
    """Whether ``axis`` is numeric, and the x position of each level (its value, or its index)."""
    if _numeric(levels):
        return True, {v: float(v) for v in levels}
    return False, {v: float(i) for i, v in enumerate(levels)}


def _lines(
    rows: Sequence[Mapping[str, Any]],
    x: Axis,
    line: Axis | None,
    metric: str,
    along: Sequence[Axis],
    fixed: str,
) -> Figure:
    fig = _new_figure()
    ax = fig.add_subplot()
    levels = _levels(x, rows)
    numeric, where = _positions(x, levels)
    groups = [(None, list(rows))] if line is None else [(v, _with(rows, line, v)) for v in _levels(line, rows)]
    drawn: list[float] = []
    predicted = metric in PREDICTED_BESIDE and any(PREDICTED in row for row in rows)
    said = False  # the legend's "predicted" is given
    for i, (level, subset) in enumerate(groups):
        points = sorted(
            ((where[row.get(x.name)], _value(row, metric)) for row in subset if _finished(row)), key=lambda p: p[0]
        )
        xs = [p[0] for p in points]
        ys = [math.nan if p[1] is None else p[1] for p in points]
        drawn += [y for y in ys if not math.isnan(y)]
        label = None if line is None else f"{line.name} = {_label(level)}"
        colour = f"C{i % 10 if i % 10 != 3 else 9}"
        ax.plot(xs, ys, ls="-" if numeric else "none", marker="o", ms=4, lw=1.2, color=colour, label=label)
        if predicted:
            got = _predicted_line(ax, subset, lambda row: where[row.get(x.name)], numeric, colour, not said)
            said, drawn = said or bool(got), drawn + got
    drawn += _mark_failed(ax, rows, lambda row: where[row.get(x.name)], metric)
    if numeric and (x.log or log_spaced(levels)) and min(where.values()) > 0:
        ax.set_xscale("log")
        if len(levels) <= 12:  # the values themselves as ticks (0.002, 0.005, ...), not powers of ten
            ax.set_xticks(list(where.values()), [_label(v) for v in levels])
            ax.minorticks_off()
    if not numeric:
        ax.set_xticks(list(where.values()), [_label(v) for v in levels], rotation=30 if len(levels) > 4 else 0)
    if _log_y(drawn):
        ax.set_yscale("log")
    ax.set(xlabel=x.name + (f" (with {', '.join(a.name for a in along)})" if along else ""), ylabel=metric)
    ax.set_title(f"{metric} against {x.name}" + (f", {fixed}" if fixed else ""))
    ax.grid(True, lw=0.3)
    handles, labels = ax.get_legend_handles_labels()
    if handles:
        order = sorted(range(len(labels)), key=lambda k: labels[k] == "predicted")  # the simulated lines first
        ax.legend([handles[k] for k in order], [labels[k] for k in order], loc="best", frameon=False)
    return fig


def _predicted_line(
    ax: Axes, rows: Sequence[Mapping[str, Any]], at: Any, numeric: bool, colour: str, labelled: bool
) -> list[float]:
    """The predicted RMS error of ``rows`` as a dashed line (open markers) of ``colour``; the values drawn.

    The first line drawn is labelled ``predicted`` in the legend; the others' carry the label too,
    hidden (matplotlib leaves out a label that starts with ``_``): one legend entry says what dashes mean.
    """
    points = sorted((at(row), v) for row in rows if (v := _value(row, PREDICTED)) is not None)
    if not points:
        return []
    ax.plot(
        [p[0] for p in points],
        [p[1] for p in points],
        ls="--" if numeric else "none",
        marker="o",
        mfc="none",
        ms=6,
        lw=1.0,
        color=colour,
        label="predicted" if labelled else "_predicted",
        gid="predicted",
    )
    return [p[1] for p in points]


def _with(rows: Sequence[Mapping[str, Any]], axis: Axis, value: Any) -> list[Mapping[str, Any]]:
    return [row for row in rows if row.get(axis.name) == value]


def _mark_failed(ax: Axes, rows: Sequence[Mapping[str, Any]], at: Any, metric: str) -> list[float]:
    """Red × for the rows that did not finish or have no value; the values drawn (for the y scale)."""
    unfinished = [row for row in rows if not _finished(row) and _value(row, metric) is not None]
    missing = [row for row in rows if _value(row, metric) is None]
    style: dict[str, Any] = {"ls": "none", "marker": "x", "ms": 8, "mew": 2.0, "color": FAILED_COLOUR, "zorder": 5}
    if unfinished:
        values = [_value(row, metric) or 0.0 for row in unfinished]
        ax.plot([at(row) for row in unfinished], values, label=_failed_label(unfinished, "not finished"), **style)
    if missing:
        edge = ax.get_xaxis_transform()  # x in data, y in axes: on the top edge
        xs = [at(row) for row in missing]
        ax.plot(xs, [1.0] * len(xs), transform=edge, clip_on=False, label=_failed_label(missing, "no value"), **style)
    return [_value(row, metric) or 0.0 for row in unfinished]


def _heatmap(rows: Sequence[Mapping[str, Any]], x: Axis, y: Axis, metric: str, fixed: str) -> Figure:
    fig = _new_figure()
    ax = fig.add_subplot()
    xs, ys = _levels(x, rows), _levels(y, rows)
    grid = np.full((len(ys), len(xs)), np.nan)
    cells: dict[tuple[int, int], Mapping[str, Any]] = {}
    for row in rows:
        i, j = ys.index(row.get(y.name)), xs.index(row.get(x.name))
        cells[(i, j)] = row
        value = _value(row, metric)
        if value is not None and _finished(row):
            grid[i, j] = value
    finite = grid[np.isfinite(grid)]
    norm: Normalize = Normalize()
    if finite.size and _log_y(list(finite)):
        norm = LogNorm(vmin=float(finite.min()), vmax=float(finite.max()))
    image = ax.imshow(grid, origin="lower", aspect="auto", norm=norm, cmap="viridis", interpolation="nearest")
    fig.colorbar(image, ax=ax, label=metric)
    failed = [(i, j, row) for (i, j), row in cells.items() if not _finished(row) or _value(row, metric) is None]
    for i, j, row in failed:
        box = Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, hatch="xx", edgecolor=FAILED_COLOUR, lw=0)
        ax.add_patch(box)
        ax.text(
            j,
            i,
            str(row.get("status", "")),
            ha="center",
            va="center",
            color=FAILED_COLOUR,
            fontsize=8,
            bbox={"facecolor": "white", "edgecolor": "none", "pad": 1.0},
        )
    for i in range(len(ys)):
        for j in range(len(xs)):
            if (i, j) not in cells:
                ax.text(j, i, "not run", ha="center", va="center", color="0.4", fontsize=7)
            elif np.isfinite(grid[i, j]) and grid.size <= _CELL_TEXT:
                r, g, b, _ = image.cmap(image.norm(grid[i, j]))
                ink = "black" if 0.299 * r + 0.587 * g + 0.114 * b > 0.5 else "white"  # luma of the cell
                ax.text(j, i, f"{grid[i, j]:.2g}", ha="center", va="center", color=ink, fontsize=7)
    ax.set_xticks(range(len(xs)), [_label(v) for v in xs], rotation=30 if len(xs) > 6 else 0)
    ax.set_yticks(range(len(ys)), [_label(v) for v in ys])
    ax.set(xlabel=x.name, ylabel=y.name)
    ax.set_title(f"{metric} over {x.name} and {y.name}" + (f", {fixed}" if fixed else ""))
    if failed:
        handle = Patch(facecolor="none", edgecolor=FAILED_COLOUR, hatch="xx")
        label = _failed_label([row for _, _, row in failed], "not finished or no value")
        ax.legend([handle], [label], loc="upper left", bbox_to_anchor=(0, -0.12), frameon=False)
    return fig


# ---------------------------------------------------------------------------------------- random draws


def _histogram(rows: Sequence[Mapping[str, Any]], metric: str, group: Axis | None) -> Figure:
    fig = _new_figure()
    ax = fig.add_subplot()
    good = [row for row in rows if _finished(row) and _value(row, metric) is not None]
    values = [_value(row, metric) or 0.0 for row in good]
    log = _log_y(values)
    if values:
        low, high = min(values), max(values)
        count = max(5, min(40, int(math.sqrt(len(values))) + 1))
        if log:
            bins = np.geomspace(low, high, count + 1)
        else:
            bins = np.linspace(low, high, count + 1) if high > low else np.array([low - 0.5, low + 0.5])
        groups = [(None, good)] if group is None else [(v, _with(good, group, v)) for v in _levels(group, good)]
        for i, (level, subset) in enumerate(groups):
            data = [_value(row, metric) or 0.0 for row in subset]
            label = f"{len(data)} points" if group is None else f"{group.name} = {_label(level)} ({len(data)})"
            ax.hist(
                data,
                bins=list(bins),
                histtype="stepfilled" if group is None else "step",
                lw=1.4,
                alpha=0.9,
                label=label,
                color=f"C{i if i < 3 else i + 1}",
            )
        if log:
            ax.set_xscale("log")
    kept = {id(row) for row in good}
    bad = [row for row in rows if id(row) not in kept]
    if bad:
        proxy = Line2D([], [], ls="none", marker="x", ms=8, mew=2.0, color=FAILED_COLOUR)
        handles, labels = ax.get_legend_handles_labels()
        ax.legend([*handles, proxy], [*labels, _failed_label(bad, "not in the histogram: not finished or no value")])
    elif values:
        ax.legend(frameon=False)
    ax.set(xlabel=metric, ylabel="points")
    ax.set_title(f"{metric} over {len(rows)} random draws")
    return fig


def _scatter(rows: Sequence[Mapping[str, Any]], random_axes: Sequence[Axis], metric: str, group: Axis | None) -> Figure:
    n = len(random_axes)
    columns = min(3, n)
    lines = math.ceil(n / columns)
    fig = _new_figure((3.2 * columns + 0.8, 2.9 * lines + 0.6))
    panels = fig.subplots(lines, columns, squeeze=False, sharey=True)
    drawn = [v for row in rows if (v := _value(row, metric)) is not None]
    predicted = metric in PREDICTED_BESIDE and any(PREDICTED in row for row in rows)
    if predicted:
        drawn += [v for row in rows if (v := _value(row, PREDICTED)) is not None]
    for k, axis in enumerate(random_axes):
        ax = panels[k // columns][k % columns]
        numbered = [row for row in rows if is_number(row.get(axis.name))]
        groups = [(None, numbered)] if group is None else [(v, _with(numbered, group, v)) for v in _levels(group, rows)]
        for i, (level, subset) in enumerate(groups):
            good = [row for row in subset if _finished(row) and _value(row, metric) is not None]
            label = "finished" if group is None else f"{group.name} = {_label(level)}"
            ax.plot(
                [float(row[axis.name]) for row in good],
                [_value(row, metric) for row in good],
                ls="none",
                marker="o",
                ms=3,
                alpha=0.7,
                color=f"C{i if i < 3 else i + 1}",
                label=label,
            )
            if predicted:  # open markers of the same colour: a scatter has no line to draw beside
                guessed = [(float(row[axis.name]), v) for row in subset if (v := _value(row, PREDICTED)) is not None]
                ax.plot(
                    [p[0] for p in guessed],
                    [p[1] for p in guessed],
                    ls="none",
                    marker="o",
                    mfc="none",
                    ms=5,
                    color=f"C{i if i < 3 else i + 1}",
                    label="predicted" if i == 0 else "_predicted",
                    gid="predicted",
                )
        _mark_failed(ax, numbered, lambda row, name=axis.name: float(row[name]), metric)
        if axis.log:
            ax.set_xscale("log")
        ax.set_xlabel(axis.name)
        ax.grid(True, lw=0.3)
        if k % columns == 0:
            ax.set_ylabel(metric)
        if k == 0:
            ax.legend(frameon=False, fontsize=7)
    for k in range(n, lines * columns):
        panels[k // columns][k % columns].set_visible(False)
    if _log_y(drawn):
        panels[0][0].set_yscale("log")
    fig.suptitle(f"{metric} against the sampled parameters ({len(rows)} draws)")
    return fig


def _sensitivity(indices: Mapping[str, Any], method: str, metric: str) -> Figure:
    """A horizontal bar chart of Sobol' (S1, ST) or Morris (mu_star, sigma) indices per parameter."""
    parameters = [str(p) for p in indices.get("parameters", ())]
    pairs = (("S1", "S1_conf"), ("ST", "ST_conf")) if "S1" in indices else (("mu_star", "mu_star_conf"), ("sigma", ""))
    for key, _ in pairs:
        if key not in indices:
            raise ValueError(f"sensitivity indices: no {key!r} (have {', '.join(indices)})")
    if not parameters:
        raise ValueError("sensitivity indices: no parameters")
    fig = _new_figure((6.5, 1.2 + 0.45 * len(parameters)))
    ax = fig.add_subplot()
    height = 0.38
    where = np.arange(len(parameters))
    for k, (key, conf) in enumerate(pairs):
        values = np.asarray(indices[key], dtype=float)
        if values.shape != (len(parameters),):
            raise ValueError(f"sensitivity indices: {key} has {values.size} values for {len(parameters)} parameters")
        error = np.asarray(indices[conf], dtype=float) if conf and conf in indices else None
        ax.barh(where + (k - 0.5) * height, values, height, xerr=error, capsize=3, label=key, color=f"C{k}")
    ax.set_yticks(where, parameters)
    ax.invert_yaxis()
    ax.axvline(0.0, color="0.3", lw=0.6)
    ax.legend(frameon=False)
    ax.set_xlabel("index" if "S1" in indices else f"elementary effect [{metric}]")
    ax.set_title(f"{_METHODS.get(method.lower(), method)} sensitivity indices of {metric}")
    ax.grid(True, axis="x", lw=0.3)
    return fig
