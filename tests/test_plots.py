"""Tier (c): ``run.png`` of real runs — what the figure says and shows, read from the Figure object."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from matplotlib import cbook
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.text import Text
from PIL import Image

from cosim.config import RunConfig
from cosim.experiment import RunResult, run
from cosim.mk_metrics import tracking_error
from cosim.plots import (
    DPI,
    ERROR_FLOOR,
    FIGSIZE,
    build_figure,
    decimate,
    defaults,
    plot_run,
    save_figure,
    title_lines,
)

#: Every onboard setting off its default, with the words the title must use for it.
ONBOARD = {
    "feedback": 1,
    "encoder_counts": 1024,
    "velocity_estimator": 1,
    "velocity_window": 6,
    "dac_bits": 12,
    "delay": 0.004,
    "jitter": 0.002,
    "jitter_distribution": 1,
    "seed": 7,
    "arithmetic": 2,
    "word_length": 24,
    "fraction_length": 12,
}
ONBOARD_WORDS = [
    "feedback odometry",
    "encoder 1024 counts/rev",
    "velocity estimator least_squares (window 6)",
    "DAC 12 bits",
    "delay 4 ms",
    "jitter 2 ms normal, seed 7",
    "arithmetic fixed 24-bit words, 12 fraction bits",
]
#: Words that name an onboard setting: none of them belongs in the title of a default run.
ONBOARD_NAMES = ("feedback", "encoder", "estimator", "DAC", "delay", "jitter", "arithmetic", "fixed", "seed")


def _run(fmus: dict[str, Path], **kw: object) -> RunResult:
    return run(RunConfig(**kw), fmus)  # type: ignore[arg-type]


def _title(fig: Figure) -> str:
    title = fig.get_suptitle()
    assert title
    return title


def _panels(fig: Figure) -> dict[str, Axes]:
    """The figure's axes by y label."""
    return {ax.get_ylabel(): ax for ax in fig.axes}


def _legend(ax: Axes) -> list[str]:
    legend = ax.get_legend()
    assert legend is not None
    return [t.get_text() for t in legend.get_texts()]


def _data_lines(ax: Axes) -> list[Line2D]:
    """The lines of ``ax`` that carry data (not the constant ±u_max marks)."""
    return [line for line in ax.get_lines() if np.ptp(np.asarray(line.get_ydata(), dtype=float)) > 0]


@pytest.fixture(scope="module")
def circle(fmus: dict[str, Path]) -> RunResult:
    """The paper's circle, first 4 s: the torques saturate at first."""
    return _run(fmus, stop_time=4.0)


def test_png_is_written_and_valid(circle: RunResult, tmp_path: Path) -> None:
    path = tmp_path / "run.png"
    plot_run(circle, path)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with Image.open(path) as image:
        image.verify()  # checks the chunks' CRCs
    with Image.open(path) as image:
        assert image.size == (round(FIGSIZE[0] * DPI), round(FIGSIZE[1] * DPI))
        pixels = np.asarray(image.convert("L"))
    assert (pixels < 128).mean() > 0.01  # lines and text were drawn, not a blank page


def test_title_of_a_default_run_names_the_run_and_no_onboard_setting(circle: RunResult) -> None:
    title = _title(build_figure(circle))
    for words in ("circle", "dt = 10 ms", "Ts = 10 ms", "gauss-seidel", "onboard: ideal (all defaults)"):
        assert words in title
    for name in ONBOARD_NAMES:
        assert name not in title
    assert "other parameters" not in title
    assert "FAILED" not in title


def test_title_names_every_non_default_setting(fmus: dict[str, Path]) -> None:
    result = _run(
        fmus,
        dt=0.01,
        stop_time=1.0,
        steps={"controller": 0.02},
        parameters={"controller": ONBOARD, "plant": {"mc": 7.5}},
    )
    assert result.ok, result.metrics["message"]
    title = _title(build_figure(result))
    for words in ("circle", "dt = 10 ms", "Ts = 20 ms", "gauss-seidel", *ONBOARD_WORDS, "plant.mc = 7.5"):
        assert words in title
    assert "(unused" not in title  # odometry feedback uses the encoders and the estimator


def test_title_says_when_a_setting_has_no_effect(fmus: dict[str, Path]) -> None:
    result = _run(fmus, stop_time=0.1, parameters={"controller": {"encoder_counts": 512}})
    assert "encoder 512 counts/rev (unused: ideal feedback)" in _title(build_figure(result))


def test_settings_given_at_their_declared_defaults_are_not_named(circle: RunResult, fmus: dict[str, Path]) -> None:
    declared = defaults(circle)
    # every onboard parameter and a model parameter, given explicitly at the FMUs' own start values
    explicit = {name: declared["controller"][name] for name in (*ONBOARD, "mc", "e")}
    result = _run(
        fmus, stop_time=4.0, parameters={"controller": explicit, "plant": {"u_max": declared["plant"]["u_max"]}}
    )
    assert title_lines(result) == title_lines(circle)


@pytest.mark.parametrize(("trajectory", "exchange"), [(2, "jacobi"), (1, "jacobi"), (2, "gauss-seidel")])
def test_title_names_trajectory_and_exchange(fmus: dict[str, Path], trajectory: int, exchange: str) -> None:
    result = _run(fmus, stop_time=0.1, exchange=exchange, parameters={"controller": {"trajectory": trajectory}})
    head = title_lines(result)[0]
    assert ("lissajous" if trajectory == 2 else "circle") in head
    assert exchange in head
    assert "controller.trajectory" not in _title(build_figure(result))  # said once, by name


def test_a_message_with_dollars_stays_plain_text(fmus: dict[str, Path]) -> None:
    """A pair of ``$`` in a failure message would start mathtext (and may not parse): it is escaped."""
    result = _run(
        fmus, parameters={"controller": {"K1_1": 1e4, "K1_2": 1e4, "u_max": 1e300}, "plant": {"u_max": 1e300}}
    )
    assert not result.ok
    result.simulation = dataclasses.replace(result.simulation, message="step of $x$ refused at $t")
    lines = title_lines(result)
    assert lines[0].endswith(r"step of \$x\$ refused at \$t")
    assert not [line for line in lines if cbook.is_math_text(line)]


def test_reference_is_a_band_under_the_track(circle: RunResult) -> None:
    """Where a good track lies on the reference, both stay visible: the track runs inside a wider, paler band."""
    ax = _panels(build_figure(circle))["y [m]"]
    lines = {str(line.get_label()): line for line in ax.get_lines()}
    ref, track = lines["reference ζ_d"], lines["control point ζ"]
    assert ref.get_zorder() < track.get_zorder()
    assert ref.get_linewidth() > 3 * track.get_linewidth()
    assert ref.get_color() != track.get_color()
    assert set(_legend(ax)) == {"reference ζ_d", "control point ζ", "axle centre"}


def test_error_panel_has_a_finite_log_view_clipped_at_the_floor(fmus: dict[str, Path]) -> None:
    # the Lissajous figure starts on the control point: |ζ − ζ_d| = 2.8e-17 m at t = 0, below the floor
    result = _run(fmus, stop_time=2.0, parameters={"controller": {"trajectory": 2}})
    ax = _panels(build_figure(result))["|ζ − ζ_d| [m]"]
    assert ax.get_yscale() == "log"
    (line,) = ax.get_lines()
    drawn = np.asarray(line.get_ydata(), dtype=float)
    assert np.isfinite(drawn).all()
    assert drawn.min() == ERROR_FLOOR
    low, high = ax.get_ylim()
    assert 0 < low <= ERROR_FLOOR
    assert np.isfinite(high)
    err = tracking_error(result.simulation, "lissajous", 0.1, 0.0)
    assert np.flatnonzero(err < ERROR_FLOOR).tolist() == [0]  # only the first row
    assert _legend(ax) == ["|ζ − ζ_d| (1 row below 1e-15 m drawn at it)"]
    assert ax.yaxis.get_major_formatter()(1e-6, 0) == "10⁻⁶"


def test_log_view_says_nothing_of_a_floor_it_does_not_use(circle: RunResult) -> None:
    fig = build_figure(circle)
    assert fig.texts[-1].get_text() == "time panels: all 401 rows"  # 401 rows, 555 pixel columns
    ax = _panels(fig)["|ζ − ζ_d| [m]"]
    assert _legend(ax) == ["|ζ − ζ_d|"]
    (line,) = ax.get_lines()
    assert np.min(line.get_ydata()) > ERROR_FLOOR


@pytest.mark.parametrize(("plant", "u_max"), [({}, 1.5), ({"u_max": 1.2}, 1.2)], ids=["default", "set"])
def test_torque_panel_marks_the_plant_limit_and_the_saturated_share(
    fmus: dict[str, Path], plant: dict[str, float], u_max: float
) -> None:
    result = _run(fmus, stop_time=4.0, parameters={"plant": plant})
    ax = _panels(build_figure(result))["torque [N·m]"]
    marks = sorted(
        float(line.get_ydata()[0]) for line in ax.get_lines() if np.ptp(np.asarray(line.get_ydata(), dtype=float)) == 0
    )
    assert marks == [-u_max, u_max]
    share = result.metrics["saturation_fraction"]
    assert share > 0.1  # the circle starts 0.9 m off: the commands saturate at first
    samples = result.metrics["controller_samples"]
    assert _legend(ax) == [
        "u₁",
        "u₂",
        f"±u_max = {u_max:g} N·m (plant), clipped in {100 * share:.3g} % of {samples} samples",
    ]


def test_failed_run_still_plots_and_says_failed(fmus: dict[str, Path], tmp_path: Path) -> None:
    unstable = {"K1_1": 1e4, "K1_2": 1e4, "u_max": 1e300}  # as tests/test_master.py: non-finite at 80 ms
    result = _run(fmus, parameters={"controller": unstable, "plant": {"u_max": 1e300}})
    assert not result.ok
    fig = build_figure(result)
    title = _title(fig)
    assert title.startswith(f"FAILED at t = {result.simulation.data[-1, 0]:g} s: ")
    assert "non-finite" in title
    torques = _data_lines(_panels(fig)["torque [N·m]"])
    assert len(torques) == 2
    assert all(len(line.get_xdata()) > 2 for line in torques)  # the rows it has
    path = tmp_path / "run.png"
    plot_run(result, path)
    with Image.open(path) as image:
        image.verify()


def test_long_runs_are_decimated_without_losing_extremes(fmus: dict[str, Path]) -> None:
    result = _run(fmus, dt=0.001, stop_time=4.0)  # 4001 rows, more than 2 per pixel column
    fig = build_figure(result)
    sim = result.simulation
    rows = len(sim.data)
    full = {"u₁": sim.column("plant.u1"), "u₂": sim.column("plant.u2")}
    panels = _panels(fig)
    for line in _data_lines(panels["torque [N·m]"]):
        y = np.asarray(line.get_ydata(), dtype=float)
        assert len(y) < rows / 2
        whole = full[str(line.get_label())]
        assert (y.min(), y.max()) == (whole.min(), whole.max())
    err = tracking_error(sim, "circle", 0.1, 0.0)
    (log_line,) = panels["|ζ − ζ_d| [m]"].get_lines()
    y = np.asarray(log_line.get_ydata(), dtype=float)
    assert len(y) < rows / 2
    assert (y.min(), y.max()) == (err.min(), err.max())
    assert fig.texts[-1].get_text() == (  # and the figure says so
        f"time panels: smallest and largest value in each of {_panels(fig)['torque [N·m]'].bbox.width:.0f} pixel "
        f"columns, of {rows} rows"
    )


def _column_extremes(t: np.ndarray, y: np.ndarray, columns: int) -> dict[int, tuple[float, float]]:
    """Smallest and largest finite ``y`` of each pixel column, one point at a time (the reference)."""
    out: dict[int, tuple[float, float]] = {}
    for ti, yi in zip(t, y, strict=True):
        if not np.isfinite(yi):
            continue
        c = min(int((ti - t[0]) / (t[-1] - t[0]) * columns), columns - 1)
        lo, hi = out.get(c, (yi, yi))
        out[c] = (min(lo, yi), max(hi, yi))
    return out


@pytest.mark.parametrize("columns", [1, 7, 100, 555])
def test_decimate_keeps_every_columns_extremes(columns: int) -> None:
    rng = np.random.default_rng(3)
    t = np.arange(5000) * 0.001
    y = np.sin(7 * t) + 0.01 * rng.standard_normal(t.size)
    y[[17, 2500, 4999]] = [5.0, -4.0, 3.0]  # one-sample spikes, one on the last row
    y[[100, 101, 3000]] = [np.nan, np.inf, -np.inf]
    td, yd = decimate(t, y, columns)
    assert np.all(np.diff(td) > 0)  # in time order, each point once
    assert len(td) <= 2 * columns + 2
    assert np.isfinite(yd).all()
    assert _column_extremes(td, yd, columns) == _column_extremes(t, y, columns)
    assert (td[0], td[-1]) == (t[0], t[-1])


def test_decimate_leaves_short_series_alone() -> None:
    t = np.arange(11) * 0.1
    y = np.cos(t)
    td, yd = decimate(t, y, 5)
    np.testing.assert_array_equal(td, t)
    np.testing.assert_array_equal(yd, y)


def test_no_text_is_mathtext(circle: RunResult, tmp_path: Path) -> None:
    fig = build_figure(circle)
    save_figure(fig, tmp_path / "run.png")  # the tick labels exist once drawn
    texts = [t.get_text() for t in fig.findobj(Text) if t.get_text()]
    assert any("ζ" in t for t in texts)
    assert any("⁻" in t for t in texts)  # the log axis' decade labels, e.g. 10⁻³
    assert not [t for t in texts if cbook.is_math_text(t)]


def test_plotting_imports_no_pyplot(fmus: dict[str, Path], tmp_path: Path) -> None:
    code = "\n".join(
        [
            "import sys",
            "from pathlib import Path",
            "from cosim.config import RunConfig",
            "from cosim.experiment import run",
            "from cosim.plots import plot_run",
            "fmus = {'plant': Path(sys.argv[1]), 'controller': Path(sys.argv[2])}",
            "plot_run(run(RunConfig(stop_time=0.5), fmus), Path(sys.argv[3]))",
            "print(sorted(m for m in sys.modules if m.startswith('matplotlib.')))",
        ]
    )
    png = tmp_path / "run.png"
    proc = subprocess.run(
        [sys.executable, "-c", code, str(fmus["plant"]), str(fmus["controller"]), str(png)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    modules = proc.stdout
    assert "'matplotlib.figure'" in modules  # it did plot, with matplotlib
    assert "'matplotlib.pyplot'" not in modules
    assert "'matplotlib.backends.backend_agg'" in modules
    assert png.stat().st_size > 0
