"""``run.png``: the paper's Fig. 4/5 — path with reference, tracking error, torques — and what ran.

:func:`build_figure` draws a run on a :class:`matplotlib.figure.Figure` with an
Agg canvas of its own; :func:`save_figure` writes it; :func:`plot_run` does both.
The title names the controller period and every setting that differs from the
FMUs' declared defaults (read from their model descriptions, not copied here).

Cheap on purpose, since every ``cosim run`` pays for it: no pyplot (no backend
machinery), a fixed layout instead of constrained layout (which measures every
text several times), no mathtext (plain Unicode labels, a Unicode log-axis
formatter, ``$`` escaped in messages), legends at fixed places, and long time
series reduced to the smallest and largest value of every pixel column
(:func:`decimate`), which draws the same picture from at most two points per
column.  The path panel is drawn from all rows: Agg simplifies long paths itself.
"""

from __future__ import annotations

import math
import textwrap
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np
from fmpy import read_model_description
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import FuncFormatter, LogLocator, MaxNLocator, NullLocator
from PIL import Image

from .experiment import RunResult
from .mk_metrics import reference, true_control_point
from .mk_system import MK

__all__ = [
    "DPI",
    "ERROR_FLOOR",
    "FIGSIZE",
    "build_figure",
    "decimate",
    "defaults",
    "plot_run",
    "save_figure",
    "title_lines",
]

#: Size [in] and resolution [dots per inch] of ``run.png`` (1100 x 640 pixels).
FIGSIZE = (11.0, 6.4)
DPI = 100
#: |ζ − ζ_d| [m] below this is drawn at it on the log scale (an exact 0 has no logarithm).  The
#: effects this tool studies are 1e-10 m and up; an ideal run settles at a few 1e-13 m.
ERROR_FLOOR = 1e-15

# Set for building and for drawing, so that a user's matplotlibrc cannot bring in TeX or mathtext.
_STYLE: dict[Any, Any] = {
    "text.usetex": False,
    "axes.formatter.use_mathtext": False,
    "axes.unicode_minus": True,
    "font.family": ["DejaVu Sans"],  # bundled with matplotlib; has ζ, subscripts and superscripts
    "font.size": 9.0,
    "legend.fontsize": 8.5,
    "axes.titlesize": 9.0,
    "axes.labelsize": 9.0,
    "text.hinting": "no_hinting",  # measured: 14 % less drawing time; looks the same at 100 dpi
}
#: Instance name to ``{parameter: value}``.
Defaults = dict[str, dict[str, float | int]]
_SUPERSCRIPT = str.maketrans("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹")
_TITLE_CHARS = 150  # characters per title line (about 0.65 em each, 10 pt, on 11 in)
_TITLE_PT = 10.0


def _declared(fmu: str) -> dict[str, float | int]:
    """Start values of the parameters declared in the model description of ``fmu`` (a path)."""
    md = read_model_description(fmu)
    convert: dict[str, Callable[[str], float | int]] = {"Real": float, "Integer": int}
    return {
        v.name: convert[v.type](v.start)
        for v in md.modelVariables
        if v.causality == "parameter" and v.start is not None and v.type in convert
    }


def defaults(result: RunResult) -> Defaults:
    """Instance name to ``{parameter: default}``: the start values the run's FMUs declare."""
    return {name: _declared(used["path"]) for name, used in result.fmus.items()}


def _settings(result: RunResult, declared: Defaults) -> Defaults:
    """Instance name to ``{parameter: value the run used}``: ``declared``, overridden by the configuration."""
    values = {instance: dict(d) for instance, d in declared.items()}
    for instance, given in result.config.parameters.items():
        values.setdefault(instance, {}).update(given)
    return values


def _choice(name: str, code: float | int) -> str:
    """The name of an integer choice of the controller (``feedback = 1`` -> ``odometry``)."""
    names = {c: n for n, c in MK.named_choices()[("controller", name)].items()}
    return names.get(int(code), f"{code:g}")


def _seconds(value: float) -> str:
    """A duration [s] in the unit that reads best (``0.0037`` -> ``3.7 ms``)."""
    if value != 0 and abs(value) < 1.0:
        return f"{value * 1e3:g} ms"
    return f"{value:g} s"


def _onboard(c: Mapping[str, float | int], d: Mapping[str, float | int]) -> tuple[list[str], set[str]]:
    """The controller's onboard settings that differ from their defaults ``d``, as words; and the names shown.

    A setting that depends on another (the jitter's distribution and seed, the
    fixed-point lengths, the least-squares window) is shown with it when that one
    is on; a setting that the run did not use says so.
    """
    odometry = _choice("feedback", c["feedback"]) == "odometry"
    unused = "" if odometry else " (unused: ideal feedback)"
    words: list[str] = []
    shown: set[str] = set()

    def differs(*names: str) -> bool:
        return any(c[n] != d[n] for n in names)

    if differs("feedback"):
        words.append(f"feedback {_choice('feedback', c['feedback'])}")
        shown.add("feedback")
    if differs("encoder_counts"):
        words.append(f"encoder {c['encoder_counts']:g} counts/rev{unused}")
        shown.add("encoder_counts")
    if differs("velocity_estimator"):
        estimator = _choice("velocity_estimator", c["velocity_estimator"])
        window = f" (window {c['velocity_window']:g})" if estimator == "least_squares" else ""
        words.append(f"velocity estimator {estimator}{window}{unused}")
        shown |= {"velocity_estimator", "velocity_window"} if window else {"velocity_estimator"}
    if differs("dac_bits"):
        words.append(f"DAC {c['dac_bits']:g} bits")
        shown.add("dac_bits")
    if differs("delay"):
        words.append(f"delay {_seconds(float(c['delay']))}")
        shown.add("delay")
    if differs("jitter"):
        distribution = _choice("jitter_distribution", c["jitter_distribution"])
        words.append(f"jitter {_seconds(float(c['jitter']))} {distribution}, seed {c['seed']:g}")
        shown |= {"jitter", "jitter_distribution", "seed"}
    if differs("arithmetic"):
        arithmetic = _choice("arithmetic", c["arithmetic"])
        if arithmetic == "fixed":
            arithmetic += f" {c['word_length']:g}-bit words, {c['fraction_length']:g} fraction bits"
            shown |= {"word_length", "fraction_length"}
        words.append(f"arithmetic {arithmetic}")
        shown.add("arithmetic")
    return words, shown


def _wrap(prefix: str, items: list[str], separator: str) -> list[str]:
    """``prefix`` and ``items`` joined by ``separator``, in lines of about :data:`_TITLE_CHARS` characters."""
    lines = [prefix + items[0]]
    for item in items[1:]:
        if len(lines[-1]) + len(separator) + len(item) > _TITLE_CHARS:
            lines[-1] += separator.rstrip()
            lines.append("    " + item)
        else:
            lines[-1] += separator + item
    return lines


def title_lines(result: RunResult, declared: Defaults | None = None) -> list[str]:
    """The lines of the figure's title: what ran, and how it ended.

    Always the trajectory, ``dt``, the controller period ``Ts`` and the exchange;
    then every onboard setting (feedback, encoder counts, velocity estimator, DAC
    bits, delay, jitter, arithmetic) and every other parameter that differs from
    the default its FMU declares (``declared``, default :func:`defaults`); a
    failed run starts with ``FAILED``.
    """
    cfg = result.config
    declared = defaults(result) if declared is None else declared
    values = _settings(result, declared)
    resolved = cfg.resolved()
    steps = resolved["steps"]
    head = [f"MK robot: {resolved['trajectory']}", f"dt = {_seconds(cfg.dt)}", f"Ts = {_seconds(steps['controller'])}"]
    if cfg.step_counts["plant"] != 1:
        head.append(f"plant step {_seconds(steps['plant'])}")
    head.append(cfg.exchange)
    onboard, shown = _onboard(values["controller"], declared["controller"])
    shown |= {"trajectory", "Ts"}
    others = [
        f"{instance}.{name} = {value:g}"
        for instance, given in cfg.parameters.items()
        for name, value in given.items()
        if not (instance == "controller" and name in shown) and value != declared.get(instance, {}).get(name)
    ]
    lines = [", ".join(head)]
    lines += _wrap("onboard: ", onboard or ["ideal (all defaults)"], "; ")
    if others:
        lines += _wrap("other parameters: ", others, ", ")
    if not result.ok:
        t_end = result.simulation.data[-1, 0]
        lines = (
            textwrap.wrap(f"FAILED at t = {t_end:g} s: {result.simulation.message or 'no message'}", _TITLE_CHARS)
            + lines
        )
    return [line.replace("$", r"\$") for line in lines]  # a pair of $ would start mathtext


def decimate(t: np.ndarray, y: np.ndarray, columns: int) -> tuple[np.ndarray, np.ndarray]:
    """The points of ``(t, y)`` that show at ``columns`` pixel columns over ``t``'s range.

    Of every column, the first smallest and the first largest ``y`` (and the very
    first and last point), in time order: at most ``2·columns + 2`` points with
    the same extremes in every column as all of them.  Non-finite ``y`` are left
    out (matplotlib would not draw them).  ``t`` must be non-decreasing.
    """
    finite = np.isfinite(y)
    t, y = t[finite], y[finite]
    n = len(t)
    if n <= 2 * columns + 2 or t[-1] == t[0]:
        return t, y
    col = np.minimum(((t - t[0]) * (columns / (t[-1] - t[0]))).astype(np.intp), columns - 1)
    starts = np.flatnonzero(np.r_[True, col[1:] != col[:-1]])
    segment = np.repeat(np.arange(len(starts)), np.diff(np.r_[starts, n]))
    keep = [np.array([0, n - 1])]
    for extreme in (np.minimum.reduceat(y, starts), np.maximum.reduceat(y, starts)):
        hits = np.flatnonzero(y == extreme[segment])  # every segment has one at least
        keep.append(hits[np.r_[True, segment[hits][1:] != segment[hits][:-1]]])
    index = np.unique(np.concatenate(keep))
    return t[index], y[index]


def _columns(fig: Figure, ax: Axes) -> int:
    """Width of ``ax`` in pixels."""
    return max(1, round(ax.get_position().width * fig.bbox.width))


def _log_label(value: float, _: float) -> str:
    """A decade as ``10⁻⁶``: plain text, no mathtext."""
    exponent = round(math.log10(value)) if value > 0 else 0
    return "1" if exponent == 0 else "10" + str(exponent).translate(_SUPERSCRIPT)


def build_figure(result: RunResult) -> Figure:
    """The figure of ``run.png`` for ``result`` (finished or failed), on an Agg canvas.

    Left: path of the control point ζ (5), of the axle centre and the reference
    ζ_d [m].  Right, against time [s]: ζ − ζ_d per axis [m]; |ζ − ζ_d| on a log
    scale [m], values below :data:`ERROR_FLOOR` drawn at it; the torques [N·m]
    the plant received, with its limit ±u_max and the share of controller
    samples with a command clipped.  The title is :func:`title_lines`.
    """
    with matplotlib.rc_context(_STYLE):
        return _build(result)


def _legend_above(ax: Axes) -> None:
    """The legend of ``ax`` in a row above its right end: it hides no data, nor the axis' offset text on the left."""
    ax.legend(
        loc="lower right",
        bbox_to_anchor=(1, 1),
        ncol=3,
        frameon=False,
        borderaxespad=0.1,
        borderpad=0.1,
        handlelength=1.8,
        columnspacing=1.0,
    )


def _build(result: RunResult) -> Figure:
    sim = result.simulation
    t = sim.column("time")
    values = result.config.values()
    e, delta = float(values["controller"]["e"]), float(values["controller"]["delta"])
    with np.errstate(over="ignore", invalid="ignore"):  # a failed run may hold huge values
        zeta = true_control_point(sim, e, delta)
        ref = reference(t, result.config.resolved()["trajectory"])
        deviation = zeta - ref
        err = np.hypot(deviation[:, 0], deviation[:, 1])
    declared = defaults(result)

    lines = title_lines(result, declared)
    fig = Figure(figsize=FIGSIZE, dpi=DPI)
    FigureCanvasAgg(fig)
    height_pt = FIGSIZE[1] * 72
    top = 1 - (len(lines) * 1.25 * _TITLE_PT + 24) / height_pt  # the title, and the legend above the top panel
    colour = "black" if result.ok else "C3"
    fig.suptitle("\n".join(lines), y=1 - 4 / height_pt, va="top", fontsize=_TITLE_PT, color=colour)
    grid = fig.add_gridspec(
        3, 2, width_ratios=(1.0, 1.45), left=0.06, right=0.985, bottom=0.085, top=top, wspace=0.17, hspace=0.25
    )
    nice = {"steps": [1, 2, 2.5, 5, 10]}

    ax_path = fig.add_subplot(grid[:, 0])
    # the reference wide and pale underneath: a track that lies on it runs inside the band, both visible
    ax_path.plot(ref[:, 0], ref[:, 1], color="0.78", lw=5.0, solid_capstyle="butt", label="reference ζ_d", zorder=1)
    ax_path.plot(zeta[:, 0], zeta[:, 1], color="C0", lw=1.3, label="control point ζ")
    ax_path.plot(sim.column("plant.x"), sim.column("plant.y"), color="C1", lw=0.8, label="axle centre")
    ax_path.set(xlabel="x [m]", ylabel="y [m]", aspect="equal", anchor="N")  # level with the top panel
    ax_path.xaxis.set_major_locator(MaxNLocator(5, **nice))
    ax_path.yaxis.set_major_locator(MaxNLocator(5, **nice))
    _legend_above(ax_path)

    ax_err = fig.add_subplot(grid[0, 1])
    ax_log = fig.add_subplot(grid[1, 1], sharex=ax_err)
    ax_u = fig.add_subplot(grid[2, 1], sharex=ax_err)
    columns = _columns(fig, ax_err)
    for axis, label in enumerate(("ζ₁ − ζ₁d", "ζ₂ − ζ₂d")):
        ax_err.plot(*decimate(t, deviation[:, axis], columns), lw=1.0, label=label)
    ax_err.set_ylabel("ζ − ζ_d [m]")
    ax_err.yaxis.set_major_locator(MaxNLocator(6, **nice))
    ax_err.xaxis.set_major_locator(MaxNLocator(7, **nice))
    ax_err.set_xlim(t[0], t[-1] if t[-1] > t[0] else t[0] + 1.0)

    clipped = int(np.count_nonzero(err < ERROR_FLOOR))
    below = f" ({clipped} {'row' if clipped == 1 else 'rows'} below {ERROR_FLOOR:g} m drawn at it)" if clipped else ""
    ax_log.plot(*decimate(t, np.maximum(err, ERROR_FLOOR), columns), color="black", lw=0.8, label=f"|ζ − ζ_d|{below}")
    ax_log.set_yscale("log")
    finite = err[np.isfinite(err)]
    if finite.size:  # whole decades, at least one, so that at least two are labelled
        low = math.floor(math.log10(max(float(finite.min()), ERROR_FLOOR)))
        high = min(max(math.ceil(math.log10(max(float(finite.max()), ERROR_FLOOR))), low + 1), 308)
        ax_log.set_ylim(10.0**low, 10.0**high)
    ax_log.yaxis.set_major_locator(LogLocator(base=10, numticks=6))
    ax_log.yaxis.set_major_formatter(FuncFormatter(_log_label))
    ax_log.yaxis.set_minor_locator(NullLocator())
    ax_log.set_ylabel("|ζ − ζ_d| [m]")

    u_max = float(_settings(result, declared)["plant"]["u_max"])
    for name, label in (("plant.u1", "u₁"), ("plant.u2", "u₂")):
        ax_u.plot(*decimate(t, sim.column(name), columns), lw=1.0, drawstyle="steps-post", label=label)
    share, samples = result.metrics.get("saturation_fraction"), result.metrics.get("controller_samples")
    saturated = "n/a" if share is None else f"{100 * share:.3g} % of {samples} samples"
    limit = f"±u_max = {u_max:g} N·m (plant), clipped in {saturated}"
    ax_u.axhline(u_max, color="0.35", lw=0.8, dashes=(5, 3), label=limit)
    ax_u.axhline(-u_max, color="0.35", lw=0.8, dashes=(5, 3))
    ax_u.set(xlabel="t [s]", ylabel="torque [N·m]")
    ax_u.yaxis.set_major_locator(MaxNLocator(5, **nice))

    for ax in (ax_err, ax_log, ax_u):
        _legend_above(ax)
    for ax in (ax_err, ax_log):
        ax.tick_params(labelbottom=False)
    for ax in (ax_path, ax_err, ax_log, ax_u):
        ax.grid(True, lw=0.3)
    rows = len(t)
    decimated = rows > 2 * columns + 2  # as decimate() does
    note = (
        f"time panels: smallest and largest value in each of {columns} pixel columns, of {rows} rows"
        if decimated
        else f"time panels: all {rows} rows"
    )
    fig.text(0.985, 0.008, note, ha="right", va="bottom", fontsize=7, color="0.4")
    return fig


def save_figure(fig: Figure, path: Path) -> None:
    """Draw ``fig`` (from :func:`build_figure`) and write it to ``path`` as PNG (8-bit RGB)."""
    canvas = fig.canvas if isinstance(fig.canvas, FigureCanvasAgg) else FigureCanvasAgg(fig)
    with matplotlib.rc_context(_STYLE):
        canvas.draw()
    # the background is opaque, so RGB loses nothing; measured: RGB at zlib level 3 takes 15 ms, where
    # matplotlib's print_png (RGBA, level 6) takes 25 ms, for a file 10 % larger
    Image.fromarray(np.asarray(canvas.buffer_rgba())[..., :3]).save(path, format="png", compress_level=3)


def plot_run(result: RunResult, path: Path) -> None:
    """Save the figure of a run (:func:`build_figure`) to ``path`` (PNG)."""
    save_figure(build_figure(result), path)
