"""The study spec: axes, ranges, zipped axes, the base step, TOML, the table, and every bad input as one line."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from cosim.errors import ConfigError
from cosim.mk_metrics import METRIC_NAMES
from cosim.sweep.spec import load_toml, parse_axis, study_from, target
from cosim.sweep.table import TableWriter, columns_for, fmu_digest, read_rows

BASE = {"dt": 0.01, "stop_time": None, "steps": {}, "parameters": {}, "exchange": "gauss-seidel"}


def _study(**kwargs: object) -> object:
    return study_from(dict(BASE), dt_given=kwargs.pop("dt_given", False), **kwargs)  # type: ignore[arg-type]


def test_a_list_a_linear_and_a_log_range() -> None:
    axis, codes = parse_axis("controller.Ts", "0.002, 0.005,0.01")
    assert codes == (0.002, 0.005, 0.01)
    assert not axis.log
    axis, codes = parse_axis("controller.encoder_counts", "0:1024:5")
    assert codes == (0, 256, 512, 768, 1024)
    assert all(type(c) is int for c in codes)  # an Integer parameter gets integers
    axis, codes = parse_axis("controller.encoder_counts", "256:4096:5:log")
    assert codes == (256, 512, 1024, 2048, 4096)
    assert axis.log
    _, codes = parse_axis("controller.Ts", "0.002:0.04:5")
    assert codes == (0.002, 0.0115, 0.021, 0.0305, 0.04)  # round-off of the computed values removed


def test_named_choices_shown_by_name_set_by_code() -> None:
    axis, codes = parse_axis("controller.velocity_estimator", "backward,least_squares")
    assert axis.values == ("backward", "least_squares")
    assert codes == (0, 1)
    axis, codes = parse_axis("trajectory", ["circle", "lissajous"])
    assert axis.name == "trajectory"
    assert codes == (1, 2)
    assert parse_axis("exchange", "gauss-seidel,jacobi")[1] == ("gauss-seidel", "jacobi")


def test_product_zip_and_names() -> None:
    study = _study(
        grid=[parse_axis("controller.Ts", "0.01,0.02")],
        zips=[
            [
                parse_axis("controller.encoder_counts", "0,1024", zipped=True),
                parse_axis("controller.velocity_estimator", "0,1", zipped=True),
            ]
        ],
    )
    assert len(study.points) == 4  # 2 periods x 2 zipped pairs, not 2 x 2 x 2
    inputs = [p.inputs for p in study.points]
    assert inputs[1] == {
        "controller.Ts": 0.01,
        "controller.encoder_counts": 1024,
        "controller.velocity_estimator": "least_squares",
    }
    assert len({p.name for p in study.points}) == 4
    assert len({p.config.digest() for p in study.points}) == 4
    assert [a.name for a in study.axes] == [
        "controller.Ts",
        "controller.encoder_counts",
        "controller.velocity_estimator",
    ]


def test_the_controller_period_is_its_step_and_the_base_step_stays_fixed() -> None:
    study = _study(grid=[parse_axis("controller.Ts", "0.002,0.005,0.01")])
    assert study.base["dt"] == pytest.approx(0.001, rel=1e-12)  # the largest step dividing 2, 5 and 10 ms
    for p, ts in zip(study.points, (0.002, 0.005, 0.01), strict=True):
        assert p.config.dt == study.base["dt"]
        assert p.config.step_counts == {"plant": 1, "controller": round(ts / study.base["dt"])}
        assert p.config.values()["controller"]["Ts"] == pytest.approx(ts, rel=1e-12)
    # with --dt given it is kept, and a period that is not a multiple of it is refused
    with pytest.raises(ConfigError, match="multiple"):
        _study(dt_given=True, grid=[parse_axis("controller.Ts", "0.002,0.01")])


@pytest.mark.parametrize(
    ("name", "values", "match"),
    [
        ("plant.nope", "1,2", "not a parameter of MKRobotPlant"),
        ("rocket.mc", "1", "not an axis"),
        ("mc", "1", "not an axis"),
        ("plant.mc", "", "no values"),
        ("plant.mc", "1,,2", "empty value"),
        ("plant.mc", "1:2", "START:STOP:COUNT"),
        ("plant.mc", "1:2:0", "count"),
        ("plant.mc", "1:2:x", "count"),
        ("plant.mc", "a:2:3", "finite number"),
        ("plant.mc", "1:nan:3", "finite number"),
        ("plant.mc", "1:2:3:cubic", "START:STOP:COUNT"),
        ("plant.mc", "0:2:3:log", "both ends > 0"),
        ("plant.mc", "1:2:1", "one value"),
        ("plant.mc", "-1,2", "> 0"),
        ("plant.mc", "5,5", "twice"),
        ("plant.mc", [], "empty list"),
        ("controller.encoder_counts", "0:1000:4", "integer"),
        ("controller.velocity_estimator", "fast", "not a known velocity_estimator choice"),
        ("exchange", "parallel", "choose one of"),
        ("controller.Ts", "0.01,-1", "> 0"),
    ],
)
def test_bad_axes_are_one_line_errors(name: str, values: object, match: str) -> None:
    with pytest.raises(ConfigError, match=match) as info:
        parse_axis(name, values)  # type: ignore[arg-type]
    assert "\n" not in str(info.value)


def test_bad_studies_are_one_line_errors() -> None:
    ts = parse_axis("controller.Ts", "0.01,0.02")
    with pytest.raises(ConfigError, match="axis twice"):
        _study(grid=[ts, ts])
    with pytest.raises(ConfigError, match="as many values"):
        _study(zips=[[ts, parse_axis("controller.encoder_counts", "0,256,1024")]])
    pair = [parse_axis("controller.encoder_counts", "0,0", zipped=True), parse_axis("plant.mc", "5,5", zipped=True)]
    with pytest.raises(ConfigError, match="combination of values is given twice"):
        _study(zips=[pair])
    with pytest.raises(ConfigError, match="no common base step"):
        _study(grid=[parse_axis("controller.Ts", "0.002:0.04:5:log")])
    with pytest.raises(ConfigError, match=r"--set controller\.encoder_counts"):
        study_from(
            {**BASE, "parameters": {"controller": {"encoder_counts": 4}}},
            dt_given=False,
            grid=[parse_axis("controller.encoder_counts", "0,256")],
        )
    with pytest.raises(ConfigError, match="needs at least one --draw"):
        _study(method="sobol")
    big = [parse_axis("plant.mc", "1:10:1000"), parse_axis("plant.mo", "1:10:1000")]
    with pytest.raises(ConfigError, match="1000 x 1000 = 1,000,000 points, more than 100,000"):
        _study(grid=big)  # refused before a single configuration is made (that would take minutes)
    with pytest.raises(ConfigError, match="window"):
        _study(window=(24.0, 10.0))
    with pytest.raises(ConfigError, match="not allowed with exchange = 'jacobi'"):
        study_from({**BASE, "exchange": "jacobi"}, dt_given=False, grid=[parse_axis("controller.delay", "0,0.005")])


def test_target_names() -> None:
    assert target("controller.Ts").kind == "step"
    assert target("trajectory") == target("controller.trajectory")
    assert target("exchange").kind == "exchange"


def test_toml_keys_are_checked(tmp_path: Path) -> None:
    good = tmp_path / "s.toml"
    good.write_text('name = "x"\n[run]\ndt = 0.001\n[grid]\n"controller.Ts" = [0.002, 0.005]\n')
    assert load_toml(good)["grid"] == {"controller.Ts": [0.002, 0.005]}
    for text, match in [
        ("colour = 1\n", "unknown key 'colour'"),
        ("[run]\nspeed = 1\n", r"unknown key 'speed' in \[run\]"),
        ("[sample]\nmethods = 'x'\n", r"unknown key 'methods' in \[sample\]"),
        ("grid = 3\n", "grid must be a table"),
        ("[grid\n", "not valid TOML"),
        ("window = [1]\n", "window must be"),
        ("fail_if = 'x'\n", "fail_if must be a list"),
    ]:
        bad = tmp_path / "bad.toml"
        bad.write_text(text)
        with pytest.raises(ConfigError, match=match) as info:
            load_toml(bad)
        assert "\n" not in str(info.value)
    with pytest.raises(ConfigError, match="cannot read"):
        load_toml(tmp_path / "missing.toml")


def test_the_table_is_valid_after_every_row_even_when_killed(tmp_path: Path) -> None:
    """A writer killed with SIGKILL at a random moment leaves whole rows only (one write per row)."""
    path = tmp_path / "points.csv"
    columns = columns_for(["plant.mc"])
    script = f"""
import sys
from cosim.sweep.table import TableWriter
w = TableWriter(sys.argv[1], {columns!r}, new=True)
i = 0
print("ready", flush=True)
while True:
    w.append({{"point": i, "name": f"p {{i}}, \\"quoted\\"", "plant.mc": 5.0 + i, "status": "ok", "reason": "",
              "wall_time": 0.5, "digest": "ab", "error_rms": 1 / 3}})
    i += 1
"""
    proc = subprocess.Popen([sys.executable, "-c", script, str(path)], stdout=subprocess.PIPE)
    assert proc.stdout is not None
    assert proc.stdout.readline() == b"ready\n"
    import time

    time.sleep(0.3)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    read_columns, rows, cut = read_rows(path)
    assert read_columns == columns
    assert not cut
    assert len(rows) > 10
    assert [r["point"] for r in rows] == list(range(len(rows)))
    assert all(r["error_rms"] == 1 / 3 and r["name"] == f'p {r["point"]}, "quoted"' for r in rows)


def test_a_cut_last_line_is_dropped(tmp_path: Path) -> None:
    path = tmp_path / "points.csv"
    columns = columns_for([])
    with TableWriter(path, columns, new=True) as w:
        w.append({"point": 0, "name": "base", "status": "ok", "error_rms": 0.25})
    with open(path, "ab") as f:
        f.write(b"1,base,ok,,0.1")  # a machine crash in the middle of a line
    _, rows, cut = read_rows(path)
    assert cut
    assert [r["point"] for r in rows] == [0]
    assert rows[0]["error_rms"] == 0.25
    assert rows[0]["error_max"] is None
    assert list(rows[0]) == columns
    assert set(METRIC_NAMES) <= set(columns)


def test_fmu_digest_sees_any_member_change(tmp_path: Path) -> None:
    import zipfile

    def make(name: str, source: bytes, stamp: str, unit: str = "m") -> Path:
        path = tmp_path / name
        with zipfile.ZipFile(path, "w") as zf:
            md = f'<fmiModelDescription guid="{{{stamp}}}" generationDateAndTime="{stamp}"><Unit name="{unit}"/>'
            zf.writestr("modelDescription.xml", md + "</fmiModelDescription>")
            zf.writestr("resources/model.py", source)
        return path

    a = fmu_digest({"plant": make("a.fmu", b"x = 1\n", "2026-01-01")})
    b = fmu_digest({"plant": make("b.fmu", b"x = 1\n", "2026-12-16")})  # rebuilt later: a new time and GUID
    c = fmu_digest({"plant": make("c.fmu", b"x = 2\n", "2026-01-01")})
    d = fmu_digest({"plant": make("d.fmu", b"x = 1\n", "2026-01-01", unit="rad")})
    assert a == b
    assert len({a, c, d}) == 3


def test_indices_take_no_value_from_a_point_that_did_not_finish() -> None:
    """A failed run keeps the metrics of the part that ran: they must not enter the Sobol' indices."""
    pytest.importorskip("SALib")
    from cosim.sweep.driver import _sensitivity
    from cosim.sweep.sampling import parse_draw

    draws = [parse_draw("plant.mc", "±10%", 7.0), parse_draw("plant.mo", "±10%", 3.0)]
    study = study_from(dict(BASE), dt_given=False, draws=draws, method="sobol", samples=8, seed=1)
    rows = [{"point": p.index, "status": "ok", "error_rms": 1.0 + p.inputs["plant.mc"]} for p in study.points]
    assert "S1" in _sensitivity(study, rows, "error_rms")
    rows[3]["status"] = "failed"  # its error_rms is of the part that ran
    indices = _sensitivity(study, rows, "error_rms")
    assert "S1" not in indices
    assert indices["unavailable"] == f"1 of {len(rows)} points have no value"
