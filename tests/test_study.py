"""The study in docs/: its tables and every number its text quotes are those of the sweeps' tables, which rerun alike.

``docs/study/encoders/points.csv`` and ``docs/study/delay/points.csv`` are what
``cosim sweep docs/study/*.toml`` wrote; ``docs/study.md`` shows them as two tables and
draws conclusions from them.  These tests rebuild the tables from the CSV files,
recompute each quoted number, and rerun two points to see that the committed rows
are what this code gives, to the bit.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import pytest

from cosim.config import RunConfig
from cosim.experiment import run
from cosim.mk_metrics import window_rms
from cosim.sweep.table import fmu_digest, point_digest, read_rows

DOCS = Path(__file__).resolve().parents[1] / "docs"
TEXT = (DOCS / "study.md").read_text()
PERIODS = (0.002, 0.005, 0.01, 0.02, 0.04)
ENCODERS = (  # (label, encoder_counts, velocity_estimator) as the rows of the first table
    ("ideal encoder", 0, "backward"),
    ("4096 counts/rev", 4096, "backward"),
    ("1024 counts/rev", 1024, "backward"),
    ("1024 counts/rev, least-squares rate", 1024, "least_squares"),
    ("256 counts/rev", 256, "backward"),
)
FRACTIONS = (0.0, 0.25, 0.5, 0.75, 1.0)


def _rows(name: str) -> list[dict[str, Any]]:
    _, rows, cut = read_rows(DOCS / "study" / name / "points.csv")
    assert not cut
    assert all(r["status"] == "ok" for r in rows)
    return rows


def _encoders() -> dict[tuple[str, float], float]:
    table = {}
    for r in _rows("encoders"):
        (label,) = [
            e[0]
            for e in ENCODERS
            if (e[1], e[2]) == (r["controller.encoder_counts"], r["controller.velocity_estimator"])
        ]
        table[label, r["controller.Ts"]] = r["error_rms_window"]
    assert len(table) == len(ENCODERS) * len(PERIODS)
    return table


def _delays() -> dict[tuple[float, float], float]:
    table = {}
    for r in _rows("delay"):
        ts = r["controller.Ts"]
        fraction = round(r["controller.delay"] / ts, 12)
        table[ts, fraction] = r["error_rms_window"]
    assert set(table) == {(ts, f) for ts in (0.01, 0.04) for f in FRACTIONS}
    return table


def _full() -> dict[tuple[str, str, float], dict[str, Any]]:
    table = {(r["plant.model"], r["controller.feedback"], r["controller.Ts"]): r for r in _rows("full")}
    assert set(table) == {(m, f, ts) for m in MODELS for f in FEEDBACKS for ts in PERIODS}
    return table


MODELS = ("simplified", "full")
FEEDBACKS = ("ideal", "odometry")


def _block(name: str) -> str:
    match = re.search(rf"<!-- table: {name} -->\n(.*?)\n<!-- end -->", TEXT, re.S)
    assert match is not None, name
    return match.group(1)


def test_the_tables_are_the_sweeps_tables() -> None:
    enc = _encoders()
    lines = [
        "| encoder \\ Ts | " + " | ".join(f"{ts * 1e3:g} ms" for ts in PERIODS) + " |",
        "| --- |" + " --- |" * len(PERIODS),
    ]
    lines += [f"| {label} | " + " | ".join(f"{enc[label, ts]:.3g}" for ts in PERIODS) + " |" for label, *_ in ENCODERS]
    assert _block("encoders") == "\n".join(lines)
    delay = _delays()
    lines = ["| Ts \\ τ/Ts | " + " | ".join(f"{f:g}" for f in FRACTIONS) + " |", "| --- |" + " --- |" * len(FRACTIONS)]
    lines += [
        f"| {ts * 1e3:g} ms | " + " | ".join(f"{delay[ts, f]:.3g}" for f in FRACTIONS) + " |" for ts in (0.01, 0.04)
    ]
    assert _block("delay") == "\n".join(lines)


def test_the_full_plant_tables_are_the_sweeps_table() -> None:
    full = _full()
    head = ["| --- |" + " --- |" * len(PERIODS)]
    lines = ["| plant, feedback \\ Ts | " + " | ".join(f"{ts * 1e3:g} ms" for ts in PERIODS) + " |", *head]
    lines += [
        f"| {m}, {f} | " + " | ".join(f"{full[m, f, ts]['error_rms_window']:.3g}" for ts in PERIODS) + " |"
        for m in MODELS
        for f in FEEDBACKS
    ]
    assert _block("full") == "\n".join(lines)
    lines = ["| feedback \\ Ts | " + " | ".join(f"{ts * 1e3:g} ms" for ts in PERIODS) + " |", *head]
    for f in FEEDBACKS:
        cells = [full["full", f, ts] for ts in PERIODS]
        shown = [f"{r['alpha_max']:.2f} / {r['alpha_rms']:.3f} / {r['alpha_beyond_fraction']:.2f}" for r in cells]
        lines.append(f"| {f} | " + " | ".join(shown) + " |")
    assert _block("full-alpha") == "\n".join(lines)


def test_every_number_the_full_plant_text_quotes() -> None:
    full = _full()
    body = [full["full", f, ts] for f in FEEDBACKS for ts in PERIODS]
    _quoted(f"The body swings up to\n  {max(r['alpha_max'] for r in body if r['controller.Ts'] < 0.04):.2f} rad")
    _quoted(
        f"beyond 0.1 rad for {full['full', 'ideal', 0.002]['alpha_beyond_fraction'] * 100:.0f} % of the run at 2 ms"
    )
    simplified = max(full["simplified", f, ts]["error_rms_window"] for f in FEEDBACKS for ts in PERIODS)
    _quoted(f"at most {simplified:.3g} m")
    steady = [full["full", f, ts]["error_rms_window"] for f in FEEDBACKS for ts in PERIODS[:-1]]
    _quoted(f"it is {min(steady):.3g}–{max(steady):.3g} m\n  from 2 to 20 ms")
    ratio = full["full", "ideal", 0.01]["error_rms_window"] / full["simplified", "odometry", 0.01]["error_rms_window"]
    _quoted(f"at 10 ms, {ratio:.0f}× the odometry's error")
    odometry, ideal = (full["full", f, 0.01]["error_rms_window"] for f in ("odometry", "ideal"))
    _quoted(f"({odometry:.3g} m against {ideal:.3g} m at 10 ms)")
    slow = [full["full", f, 0.04] for f in FEEDBACKS]
    _quoted(
        f"({slow[0]['error_rms_window']:.3g} m with the true state, {slow[1]['error_rms_window']:.3g} m with odometry)"
    )
    _quoted(f"({slow[0]['alpha_rms']:.3f} and {slow[1]['alpha_rms']:.3f} rad)")


def _quoted(text: str) -> None:
    assert text in TEXT, text


def test_every_number_the_text_quotes() -> None:
    enc = _encoders()
    ideal = [enc["ideal encoder", ts] for ts in PERIODS]
    doublings = [ideal[i + 1] / ideal[i] for i in (2, 3)]  # 10 -> 20 -> 40 ms
    _quoted(f"{min(doublings):.1f}–{max(doublings):.1f}× per doubling of Ts from 10 ms up")
    _quoted(f"{ideal[1] / ideal[0]:.1f}× from 2 to 5 ms")
    best = min(PERIODS, key=lambda ts: enc["4096 counts/rev", ts])
    assert best == 0.005
    _quoted("4096 counts/rev: the best period is near 5 ms")
    worse = enc["4096 counts/rev", 0.002] / enc["4096 counts/rev", 0.005]
    assert round(worse) == 15
    _quoted("2 ms is about 15× worse")
    assert enc["1024 counts/rev", 0.04] < enc["1024 counts/rev", 0.02]  # "still falls at 40 ms"
    assert enc["256 counts/rev", 0.002] > 0.9
    assert enc["256 counts/rev", 0.005] > 0.9  # "errors near 1 m"
    assert enc["256 counts/rev", 0.01] < 0.5
    ls, bd = "1024 counts/rev, least-squares rate", "1024 counts/rev"
    _quoted(f"cuts the error {enc[bd, 0.002] / enc[ls, 0.002]:.1f}× at 2 ms")
    _quoted(f"{enc[bd, 0.005] / enc[ls, 0.005]:.1f}× at 5 ms")
    from_5 = PERIODS[1:]
    _quoted(
        f"between {min(enc[ls, ts] for ts in from_5) * 1e3:.2f} and\n  {max(enc[ls, ts] for ts in from_5) * 1e3:.2f} mm"
    )
    _quoted(f"from {min(enc[bd, ts] for ts in from_5) * 1e3:.2f} to {max(enc[bd, ts] for ts in from_5) * 1e3:.2f} mm")
    delay = _delays()
    for ts in (0.01, 0.04):  # "about linearly": every step of Ts/4 adds within 15 % of the mean step
        steps = [delay[ts, FRACTIONS[i + 1]] - delay[ts, FRACTIONS[i]] for i in range(4)]
        mean = sum(steps) / 4
        assert all(abs(s / mean - 1) < 0.15 for s in steps), steps
    _quoted(f"{delay[0.01, 1.0] / delay[0.01, 0.0]:.1f}× at 10 ms, {delay[0.04, 1.0] / delay[0.04, 0.0]:.1f}× at 40 ms")
    _quoted(f"{delay[0.04, 0.0] / delay[0.01, 0.0]:.1f}× for 4× the\n  period")


@pytest.mark.parametrize(
    ("sweep", "pick"),
    [
        (
            "encoders",
            {
                "controller.Ts": 0.005,
                "controller.encoder_counts": 1024,
                "controller.velocity_estimator": "least_squares",
            },
        ),
        ("delay", {"controller.Ts": 0.04, "controller.delay": 0.02}),
        ("full", {"controller.Ts": 0.01, "controller.feedback": "odometry", "plant.model": "full"}),
    ],
)
def test_a_committed_row_is_what_this_code_gives(fmus: dict[str, Path], sweep: str, pick: dict[str, Any]) -> None:
    import json

    (row,) = [r for r in _rows(sweep) if all(r[k] == v for k, v in pick.items())]
    study = json.loads((DOCS / "study" / sweep / "study.json").read_text())["study"]
    base = study["base"]
    parameters = {i: dict(v) for i, v in base["parameters"].items()}
    codes = {"backward": 0, "least_squares": 1, "odometry": 1, "full": 1}
    for key, value in pick.items():
        instance, name = key.split(".")
        if name != "Ts":
            parameters.setdefault(instance, {})[name] = codes.get(value, value)
    config = RunConfig(dt=base["dt"], steps={"controller": pick["controller.Ts"]}, parameters=parameters)
    # the very configuration and FMUs the row was made with: its digest covers both (and the window)
    assert point_digest(fmu_digest(fmus), config.digest(), tuple(study["window"])) == row["digest"]
    result = run(config, fmus)
    start, stop = study["window"]
    # the configuration and FMUs are the row's (the digest above); the metrics are numpy's means over the rows,
    # which differ between numpy versions in the last bits (measured on the full plant's row: error_rms
    # 0.18225848375432585 with numpy 2.1.3, the lowest pyproject allows, against ...582 with the newest):
    # within a few ulps
    ulps = {"rel": 4 * 2.0**-52, "abs": 0}
    assert window_rms(result.simulation, config.values(), start, stop) == pytest.approx(row["error_rms_window"], **ulps)
    assert result.metrics["error_rms"] == pytest.approx(row["error_rms"], **ulps)
