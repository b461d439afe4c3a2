"""Tier (c): the controller's gyro (``body_rate``, ``gyro_*``) and ``l = 0`` against a hostile user, through
the doors other than ``cosim run --set`` (which refuses bad values from the FMUs themselves): the export, and
an SSP edited by hand.
"""

from __future__ import annotations

import csv
import json
import math
import sys
import zipfile
from pathlib import Path

import pytest

from cosim.cli import main
from cosim.sweep.sampling import parse_draw
from cosim.sweep.spec import parse_axis, study_from
from fmu_src import mk_sensors
from fmu_src.mk_variables import CONTROLLER, PLANT, by_name


def _one_error(capsys: pytest.CaptureFixture[str], command: str) -> str:
    """The one line of stderr that is not a warning: the error, with no traceback."""
    lines = [line for line in capsys.readouterr().err.splitlines() if ": warning: " not in line]
    assert len(lines) == 1, lines
    assert lines[0].startswith(f"cosim {command}: error: ")
    return lines[0]


@pytest.mark.parametrize("fmt", ["ssp", "osp"])
@pytest.mark.parametrize(
    ("settings", "expected"),
    [
        (["controller.body_rate=gyro", "controller.gyro_noise=-1"], "controller.gyro_noise = -1.0 is not allowed"),
        (["controller.gyro_bias=0.02"], "controller.gyro_bias = 0.02 is not allowed with body_rate = plant"),
        (["plant.l=-0.1"], "plant.l = -0.1 is not allowed"),
    ],
)
def test_an_export_refuses_what_the_fmus_refuse(
    fmt: str, settings: list[str], expected: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Was: exit 0 and an export that no tool can run (the FMU refuses it at instantiation); now as cosim run."""
    out = tmp_path / ("MK.ssp" if fmt == "ssp" else "osp")
    args = [a for s in settings for a in ("--set", s)]
    assert main(["export", fmt, *args, "--out", str(out)]) == 2
    assert expected in _one_error(capsys, f"export {fmt}")
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []  # nothing half-written beside it either
    # cosim run says the same of the same options
    assert main(["run", *args, "--stop-time", "0.1", "--no-plot", "--out", str(tmp_path / "run")]) == 2
    assert expected in _one_error(capsys, "run")


def test_an_export_of_the_gyro_and_l_0_is_written(tmp_path: Path) -> None:
    """The values the FMUs accept still export (l = 0, the gyro with all three parameters, -0.0)."""
    out = tmp_path / "MK.ssp"
    sets = ["plant.l=0", "controller.l=-0.0", "controller.body_rate=gyro", "controller.gyro_noise=0.05"]
    sets += ["controller.gyro_bias=-0.0", "controller.gyro_lsb=5e-324", "controller.feedback=odometry"]
    assert main(["export", "ssp", *(a for s in sets for a in ("--set", s)), "--out", str(out)]) == 0
    assert out.is_file()


def _edited(exported: Path, tmp_path: Path, old: str, new: str) -> Path:
    """The export unpacked, with its SystemStructure.ssd's only ``old`` replaced by ``new``."""
    folder = tmp_path / "unpacked"
    with zipfile.ZipFile(exported) as zf:
        zf.extractall(folder)
    ssd = folder / "SystemStructure.ssd"
    text = ssd.read_text(encoding="utf-8")
    assert text.count(old) == 1, old
    ssd.write_text(text.replace(old, new), encoding="utf-8")
    return ssd


@pytest.mark.parametrize("unit", ["m", "kg", "1/s", "deg/s"])
def test_a_parameter_value_in_another_unit_is_refused(
    unit: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Was: an ``ssv:Real`` value's unit was ignored: gyro_noise = 0.05 m ran as 0.05 rad/s, exit 0."""
    exported = tmp_path / "MK.ssp"
    sets = ["controller.feedback=odometry", "controller.body_rate=gyro", "controller.gyro_noise=0.05"]
    assert main(["export", "ssp", *(a for s in sets for a in ("--set", s)), "--out", str(exported)]) == 0
    capsys.readouterr()
    old = '<ssv:Real value="0.05" unit="rad/s"/>'
    ssd = _edited(exported, tmp_path, old, old.replace("rad/s", unit))
    out = tmp_path / "run"
    assert main(["run", str(ssd), "--stop-time", "0.1", "--no-plot", "--out", str(out)]) == 2
    line = _one_error(capsys, "run")
    assert "ssv:Parameter controller.gyro_noise" in line
    assert f"unit {unit!r} differs from the FMU's 'rad/s'" in line
    assert not out.exists() or list(out.iterdir()) == []


@pytest.mark.parametrize(("reading", "lsb"), [(1.7e308, 1e308), (-1.7e308, 1e308), (sys.float_info.max, 3.0)])
def test_a_reading_rounded_past_the_largest_float_stays_finite(reading: float, lsb: float) -> None:
    """Was: round(1.7) * 1e308 = inf, an infinite reading (and ``inf`` in results.csv) from a finite rate."""
    got = mk_sensors.gyro_rate(reading, 0.0, 0.0, lsb)
    assert math.isfinite(got)
    # the nearest finite level, one toward zero from the one that overflows: within one lsb of the reading, or
    # (lsb = 3 at the largest float) within the float grid there, 4 ulps (the levels k*lsb are floats too)
    assert abs(got - reading) <= max(lsb, 4 * math.ulp(reading))
    assert abs(got) <= abs(reading)


def test_an_overflowing_gyro_reading_leaves_no_inf_in_the_results(tmp_path: Path) -> None:
    """The run fails (the odometry's travel is beyond any float), but says so, and every cell is finite."""
    out = tmp_path / "run"
    sets = ["plant.model=full", "plant.h_max=0.002", "controller.feedback=odometry", "controller.body_rate=gyro"]
    sets += ["controller.gyro_bias=1.7e308", "controller.gyro_lsb=1e308"]
    code = main(["run", *(a for s in sets for a in ("--set", s)), "--stop-time", "0.1", "--no-plot", "--out", str(out)])
    assert code == 1
    with (out / "results.csv").open() as f:
        rows = list(csv.reader(f))
    assert len(rows) > 2
    assert all(math.isfinite(float(cell)) for row in rows[1:] for cell in row)
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["status"] == "failed"
    assert "\n" not in metrics["message"]


@pytest.mark.parametrize("seed", [2, 4])  # seeds whose first noise draw overflows the sum (measured)
def test_a_gyro_reading_that_overflows_saturates_at_the_largest_float(seed: int, tmp_path: Path) -> None:
    """Was: bias 1e308 plus a noise draw of 1e308 read inf (``inf`` in results.csv's alpha_dot_hat)."""
    out = tmp_path / "run"
    sets = ["plant.model=full", "plant.h_max=0.002", "controller.feedback=odometry", "controller.body_rate=gyro"]
    sets += ["controller.gyro_bias=1e308", "controller.gyro_noise=1e308", f"controller.seed={seed}"]
    code = main(["run", *(a for s in sets for a in ("--set", s)), "--stop-time", "0.1", "--no-plot", "--out", str(out)])
    assert code == 1
    with (out / "results.csv").open() as f:
        rows = list(csv.reader(f))
    assert all(math.isfinite(float(cell)) for row in rows[1:] for cell in row)
    assert mk_sensors.gyro_rate(0.0, 1e308, 1e308, 0.0) == sys.float_info.max
    assert mk_sensors.gyro_rate(0.0, -1e308, -math.inf, 0.0) == -sys.float_info.max


def test_a_gyro_bias_moves_the_estimate_on_the_simplified_plant_too(tmp_path: Path) -> None:
    """The simplified plant's rate is 0, but the gyro reads its bias: the odometry's travel drifts by R·b per second.

    Bounds: a travel error of R·b·Ts per sample along the heading adds up to at most R·b·T (all in one
    direction); on the circle (ω = π/4 rad/s) it turns with the heading, which alone gives an amplitude of
    2·R·b/ω = 0.013 m: the measured error must lie between half of that and R·b·T, and far above the plant
    rate's (the README's 0.021 m against 1.4e-5 m).
    """
    metrics = {}
    for name, extra in (("plant", []), ("gyro", ["controller.gyro_bias=0.02"])):
        out = tmp_path / name
        sets = ["controller.feedback=odometry", f"controller.body_rate={name}", *extra]
        assert main(["run", *(a for s in sets for a in ("--set", s)), "--no-plot", "--out", str(out)]) == 0
        metrics[name] = json.loads((out / "metrics.json").read_text())["odometry_pose_error_max"]
    r, b, t_end, w = 0.254, 0.02, 32.0, math.pi / 4.0
    assert 0.5 * 2.0 * r * b / w < metrics["gyro"] <= r * b * t_end
    assert metrics["gyro"] > 100.0 * metrics["plant"]
    assert metrics["gyro"] == pytest.approx(0.021, abs=5e-4)  # the README's number, to its digits


def test_points_whose_values_agree_to_six_digits_have_names_of_their_own() -> None:
    """Was: gyro_bias = 0.001 and 0.0010000001 both named ``controller.gyro_bias=0.001`` (names must be unique)."""
    base = {"dt": 0.01, "stop_time": None, "steps": {}, "parameters": {}, "exchange": "gauss-seidel"}
    base["parameters"] = {"controller": {"feedback": 1, "body_rate": 1}}
    study = study_from(base, dt_given=False, grid=[parse_axis("controller.gyro_bias", "0.001,0.0010000001,5e-324")])
    names = [p.name for p in study.points]
    # each name gives its value back exactly, with as few digits as that takes (6 at least, as %g shows them)
    assert names == [
        "controller.gyro_bias=0.001",
        "controller.gyro_bias=0.0010000001",
        "controller.gyro_bias=4.94066e-324",
    ]


@pytest.mark.parametrize(
    ("name", "text"),
    [
        ("controller.gyro_bias", "normal(0,1e308)"),  # was: a point drew -inf, and the FMU rejected it
        ("controller.gyro_noise", "lognormal(0.01,1000)"),  # was: OverflowError (a traceback) in exp
        ("plant.mc", "lognormal(7,1000)"),  # was: draws of 0.0 (exp underflows), rejected by the FMU; or a traceback
        ("plant.l", "lognormal(0.12,200)"),
    ],
)
def test_a_draw_beyond_the_float_range_is_refused(
    name: str, text: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The README: a draw that could leave the parameter's limits is refused, so no drawn point is rejected."""
    out = tmp_path / "sweep"
    args = ["sweep", "--draw", f"{name}={text}", "--samples", "64", "--stop-time", "0.1", "--no-plot"]
    assert main([*args, "--workers", "1", "--out", str(out)]) == 2
    line = _one_error(capsys, "sweep")
    assert name in line
    assert "floating point" in line
    assert not out.exists()


@pytest.mark.parametrize("text", ["lognormal(7,0.1)", "normal(7,1,1,13)", "lognormal(7,30)"])
def test_a_draw_within_the_float_range_is_kept(text: str) -> None:
    """The check costs nothing to draws whose extremes are finite (and > 0 for a mass)."""
    variable = by_name(PLANT)["mc"]
    draw = parse_draw("plant.mc", text, 7.0, variable=variable)
    assert 0.0 < draw.ppf(0.0) <= draw.ppf(1.0) < math.inf  # the extreme draws, u clipped to [2^-53, 1 - 2^-53]


def test_a_uniform_draw_wider_than_the_float_range_spreads_over_it() -> None:
    """Was: uniform(-1e308,1e308) drew 1e308 at every u (HIGH - LOW overflows to inf)."""
    variable = by_name(CONTROLLER)["gyro_bias"]
    draw = parse_draw("controller.gyro_bias", "uniform(-1e308,1e308)", 0.0, variable=variable)
    # the quantile of a uniform is linear: u = 0.25 is a quarter of the way, 0.5 the middle (0 here)
    assert draw.ppf(0.5) == 0.0
    assert draw.ppf(0.25) == pytest.approx(-0.5e308, rel=1e-15)  # a few roundings of one operation each
    # u is clipped to [2^-53, 1 - 2^-53]: the ends are 2^-52 (relative) inside LOW and HIGH
    assert draw.ppf(0.0) == pytest.approx(-1e308, rel=1e-15)
    assert draw.ppf(1.0) == pytest.approx(1e308, rel=1e-15)
    assert draw.ppf(1.0) <= 1e308
