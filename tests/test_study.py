"""The study in docs/: its tables and every number its text quotes are those of the sweeps' tables, which rerun alike.

``docs/study/{encoders,delay,full,gains,lissajous,odometry}/points.csv`` are what
``cosim sweep docs/study/*.toml`` wrote, and ``docs/study/full/series.json`` what
``docs/study/series.py`` wrote; ``docs/study.md`` shows them as tables and draws
conclusions from them.  These tests rebuild the tables from those files (``python
tests/test_study.py`` writes those of the later sections into the text), recompute each
quoted number, and rerun a point of each sweep to see that the committed rows are what
this code gives (the series are checked against the sweeps' rows in test_study_series.py),
and recompute the prediction of a few of them (every sweep ran with ``--predict``).
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any

import pytest

from cosim.config import RunConfig
from cosim.experiment import run
from cosim.mk_metrics import window_rms
from cosim.sweep.table import fmu_digest, point_digest, read_rows
from fmu_src import mk_variables

DOCS = Path(__file__).resolve().parents[1] / "docs"
SWEEPS = ("encoders", "delay", "full", "gains", "lissajous", "odometry")  # docs/study/*.toml, each run with --predict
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


#: The gain pairs of gains.toml and lissajous.toml, as (K0, K1) on both axes: the paper's, softer, stiffer
GAINS = ((10.0, 5.0), (2.5, 2.5), (40.0, 10.0))
GAIN_PERIODS = (0.01, 0.02, 0.04)
GAIN_SWEEPS = {"gains": "circle", "lissajous": "Lissajous"}  # the sweep's folder, the trajectory as the table says


def _gains(name: str) -> dict[tuple[float, str, str, float], dict[str, Any]]:
    """The rows of gains.toml's or lissajous.toml's table by (K0, plant model, feedback, Ts)."""
    table = {}
    for r in _rows(name):
        k0, k1 = r["controller.K0_1"], r["controller.K1_1"]
        assert (k0, k1) == (r["controller.K0_2"], r["controller.K1_2"])
        assert (k0, k1) in GAINS
        table[k0, r["plant.model"], r["controller.feedback"], r["controller.Ts"]] = r
    expected = {(g[0], m, f, ts) for g in GAINS for m in MODELS for f in FEEDBACKS for ts in GAIN_PERIODS}
    assert set(table) == expected
    return table


def gain_tables() -> dict[str, str]:
    """The study's tables of the two gain sweeps, as docs/study.md shows them (between its table markers)."""
    head = "| --- |" + " --- |" * len(GAIN_PERIODS)
    periods = " | ".join(f"{ts * 1e3:g} ms" for ts in GAIN_PERIODS)
    blocks = {}
    alpha = [f"| trajectory, gains, feedback \\ Ts | {periods} |", head]
    for name, trajectory in GAIN_SWEEPS.items():
        rows = _gains(name)
        lines = [f"| gains, plant, feedback \\ Ts | {periods} |", head]
        for k0, k1 in GAINS:
            for m in MODELS:
                for f in FEEDBACKS:
                    cells = " | ".join(f"{rows[k0, m, f, ts]['error_rms_window']:.3g}" for ts in GAIN_PERIODS)
                    lines.append(f"| K0 = {k0:g}, K1 = {k1:g}; {m}, {f} | {cells} |")
            for f in FEEDBACKS:
                cells = " | ".join(
                    f"{r['alpha_max']:.2f} / {r['alpha_rms']:.3f} / {r['alpha_beyond_fraction']:.2f}"
                    for r in (rows[k0, "full", f, ts] for ts in GAIN_PERIODS)
                )
                alpha.append(f"| {trajectory}; K0 = {k0:g}, K1 = {k1:g}; {f} | {cells} |")
        blocks[name] = "\n".join(lines)
    blocks["gains-alpha"] = "\n".join(alpha)
    return blocks


SERIES_SPANS = ((2.0, 4.0), (10.0, 12.0), (18.0, 20.0), (22.0, 24.0))  # [s] the envelope's columns, then the last 2 s


def _series() -> dict[tuple[str, float, str, str], dict[str, Any]]:
    """The committed runs of docs/study/series.py by (trajectory, Ts, plant, feedback)."""
    import json

    runs = json.loads((DOCS / "study" / "full" / "series.json").read_text())["runs"]
    table = {(r["trajectory"], r["Ts"], r["plant"], r["feedback"]): r for r in runs}
    assert len(table) == len(runs)
    assert all(r["status"] == "ok" for r in runs)
    return table


def series_table() -> str:
    """The full plant's swing over time (series.json), as docs/study.md shows it."""
    spans = " | ".join(f"{a:g}–{b:g} s" for a, b in SERIES_SPANS)
    lines = [
        f"| trajectory, Ts, feedback | {spans} | last 2 s | frequency [rad/s] | error_rms_window [m] |",
        "| --- |" + " --- |" * (len(SERIES_SPANS) + 3),
    ]
    for (trajectory, ts, plant, feedback), r in _series().items():
        if plant != "full":
            continue
        envelope = {(a, b): m for a, b, m in r["metrics"]["alpha_envelope"]}
        cells = [f"{envelope[span]:.2f}" for span in SERIES_SPANS]
        cells.append(f"{r['metrics']['alpha_envelope'][-1][2]:.2f}")
        cells.append(f"{r['metrics']['alpha_frequency']:.2f}")
        cells.append(f"{r['metrics']['error_rms_window']:.3g}")
        lines.append(f"| {trajectory}, {ts * 1e3:g} ms, {feedback} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


REVERSAL_SPANS = tuple((float(a), float(a + 2)) for a in range(2, 24, 4))  # [s] 2-4, 6-8, ..., 22-24


def reversal_table() -> str:
    """The share of the full plant's controller samples whose torque u1 reverses sign (series.json)."""
    spans = " | ".join(f"{a:g}–{b:g} s" for a, b in REVERSAL_SPANS)
    lines = [f"| trajectory, Ts, feedback | {spans} | window |", "| --- |" + " --- |" * (len(REVERSAL_SPANS) + 1)]
    for (trajectory, ts, plant, feedback), r in _series().items():
        if plant != "full":
            continue
        shares = {(a, b): s for a, b, s in r["metrics"]["torque_reversal_spans"]}
        cells = [f"{shares[span]:.2f}" for span in REVERSAL_SPANS] + [f"{r['metrics']['torque_reversals']:.2f}"]
        lines.append(f"| {trajectory}, {ts * 1e3:g} ms, {feedback} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


#: The prediction's columns (cosim sweep --predict): the predicted RMS error, whether the linear loop's torques
#: reach u_max, and the note of a point the linear model does not describe
PREDICTED, SATURATES, NOTE = "predicted.error_rms", "predicted.saturates", "predicted.note"


def _ratio(row: dict[str, Any]) -> float:
    """Simulated over predicted RMS error of one row (both there)."""
    return float(row["error_rms_window"] / row[PREDICTED])


def _times(ratio: float) -> str:
    """A ratio as the prediction tables show it: two decimals below 10, whole numbers up to 1e4, then a power of ten."""
    if ratio >= 1e4:
        return f"{ratio:.1e}"
    return f"{ratio:.0f}" if ratio >= 10 else f"{ratio:.2f}"


def _predicted_cell(row: dict[str, Any]) -> str:
    """``predicted (×simulated/predicted)``, ``*`` where the linear loop's torques reach u_max; or ``not modelled``."""
    if row[PREDICTED] is None:
        assert "is not modelled by the linear prediction" in row[NOTE], row[NOTE]
        return "not modelled"
    star = "*" if row[SATURATES] else ""
    return f"{row[PREDICTED]:.3g}{star} (×{_times(_ratio(row))})"


def predicted_tables() -> dict[str, str]:
    """The prediction beside the simulation, a table per sweep, as docs/study.md shows them."""
    blocks = {}
    periods = " | ".join(f"{ts * 1e3:g} ms" for ts in PERIODS)
    rows = {
        (r["controller.encoder_counts"], r["controller.velocity_estimator"], r["controller.Ts"]): r
        for r in _rows("encoders")
    }
    lines = [f"| encoder \\ Ts | {periods} |", "| --- |" + " --- |" * len(PERIODS)]
    for label, counts, estimator in ENCODERS:
        cells = " | ".join(_predicted_cell(rows[counts, estimator, ts]) for ts in PERIODS)
        lines.append(f"| {label} | {cells} |")
    blocks["encoders-predicted"] = "\n".join(lines)
    delays = {(r["controller.Ts"], round(r["controller.delay"] / r["controller.Ts"], 12)): r for r in _rows("delay")}
    lines = ["| Ts \\ τ/Ts | " + " | ".join(f"{f:g}" for f in FRACTIONS) + " |", "| --- |" + " --- |" * len(FRACTIONS)]
    for ts in (0.01, 0.04):
        cells = " | ".join(f"{delays[ts, f][PREDICTED]:.3g} ({_ratio(delays[ts, f]) - 1:+.1e})" for f in FRACTIONS)
        lines.append(f"| {ts * 1e3:g} ms | {cells} |")
    blocks["delay-predicted"] = "\n".join(lines)
    full = _full()
    lines = [f"| plant, feedback \\ Ts | {periods} |", "| --- |" + " --- |" * len(PERIODS)]
    for m in MODELS:
        for f in FEEDBACKS:
            lines.append(f"| {m}, {f} | " + " | ".join(_predicted_cell(full[m, f, ts]) for ts in PERIODS) + " |")
    blocks["full-predicted"] = "\n".join(lines)
    periods = " | ".join(f"{ts * 1e3:g} ms" for ts in GAIN_PERIODS)
    for name in GAIN_SWEEPS:
        gains = _gains(name)
        lines = [f"| gains, feedback \\ Ts | {periods} |", "| --- |" + " --- |" * len(GAIN_PERIODS)]
        for k0, k1 in GAINS:
            for f in FEEDBACKS:
                cells = " | ".join(_predicted_cell(gains[k0, "simplified", f, ts]) for ts in GAIN_PERIODS)
                lines.append(f"| K0 = {k0:g}, K1 = {k1:g}; {f} | {cells} |")
        blocks[f"{name}-predicted"] = "\n".join(lines)
    circle = {ts: rows[0, "backward", ts] for ts in GAIN_PERIODS}  # encoders.toml's ideal encoders
    liss = {r["controller.Ts"]: r for r in _rows("odometry")}
    assert set(liss) == set(GAIN_PERIODS)
    lines = [f"| trajectory (sweep) \\ Ts | {periods} |", "| --- |" + " --- |" * len(GAIN_PERIODS)]
    for label, odometry in (("circle (encoders.toml)", circle), ("Lissajous (odometry.toml)", liss)):
        cells = [f"{odometry[ts]['error_rms_window']:.3g} / {_predicted_cell(odometry[ts])}" for ts in GAIN_PERIODS]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    blocks["odometry-predicted"] = "\n".join(lines)
    return blocks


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


def test_the_gain_tables_are_the_sweeps_tables() -> None:
    for name, text in _blocks().items():
        assert _block(name) == text, name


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


def _span(values: list[float], digits: str) -> str:
    """``min–max`` of ``values`` in the format ``digits`` (a range the text quotes)."""
    return f"{min(values):{digits}}–{max(values):{digits}}"


def test_every_number_the_gain_text_quotes() -> None:
    circle, liss, series, full = _gains("gains"), _gains("lissajous"), _series(), _full()
    paper = [liss[10.0, "full", f, ts] for f in FEEDBACKS for ts in GAIN_PERIODS]
    _quoted(f"beyond 0.1 rad for {_span([r['alpha_beyond_fraction'] * 100 for r in paper], '.0f')} % of the run")
    _quoted(f"the steady\n  error is {_span([r['error_rms_window'] for r in paper], '.3g')} m")
    simplified = [liss[10.0, "simplified", f, ts]["error_rms_window"] for f in FEEDBACKS for ts in GAIN_PERIODS]
    _quoted(f"where the simplified plant's is {_span(simplified, '.3g')} m")
    swinging = [r for k, r in series.items() if k[2] == "full"]
    _quoted(f"at {_span([r['metrics']['alpha_frequency'] for r in swinging], '.2f')} rad/s")
    _quoted(f"near the\n  error dynamics' {math.sqrt(10):.2f} rad/s")
    envelope = {k: {(a, b): m for a, b, m in r["metrics"]["alpha_envelope"]} for k, r in series.items()}
    growing = envelope["lissajous", 0.01, "full", "ideal"]
    _quoted(f"from {growing[2.0, 4.0]:.2f} rad in 2–4 s to {growing[18.0, 20.0]:.2f} rad by 18–20 s at 10 ms")
    saturated = [liss[10.0, m, "ideal", 0.01]["saturation_fraction"] for m in ("full", "simplified")]
    _quoted(f"saturated at {saturated[0] * 100:.1f} % of the samples at 10 ms ({saturated[1] * 100:.1f} % on the")
    last = series["lissajous", 0.01, "full", "ideal"]["metrics"]["alpha_envelope"][-1]
    assert last[:2] == [254.0, 256.0]  # the reference stops at 192 s
    _quoted(f"({last[2]:.2f} rad in the last 2 s)")
    soft = [liss[2.5, "full", f, ts] for f in FEEDBACKS for ts in GAIN_PERIODS]
    _quoted(f"the largest |α| is {max(r['alpha_max'] for r in soft):.2f} rad")
    assert {f"{r['alpha_rms']:.3f}" for r in soft} == {"0.012"}
    _quoted("(RMS 0.012 rad)")
    soft_circle = [circle[2.5, "full", f, ts]["alpha_beyond_fraction"] * 100 for f in FEEDBACKS for ts in GAIN_PERIODS]
    _quoted(f"beyond 0.1 rad for\n  {_span(soft_circle, '.0f')} % of the run")
    _quoted(
        f"({circle[10.0, 'full', 'ideal', 0.01]['alpha_beyond_fraction'] * 100:.0f} % at the paper's gains at 10 ms)"
    )
    _quoted(f"{circle[2.5, 'full', 'ideal', 0.01]['error_rms_window']:.3g} m on\n  the circle at 10 ms")
    _quoted(f"and {_span([r['error_rms_window'] for r in soft], '.3g')} m on the Lissajous figure")
    ratio = (
        liss[2.5, "full", "ideal", 0.01]["error_rms_window"]
        / liss[2.5, "simplified", "ideal", 0.01]["error_rms_window"]
    )
    _quoted(
        f"({ratio:.0f}× the simplified plant's\n  {liss[2.5, 'simplified', 'ideal', 0.01]['error_rms_window']:.3g} m"
    )
    stiff = [circle[40.0, "full", f, ts] for f in FEEDBACKS for ts in GAIN_PERIODS]
    errors = _span([r["error_rms_window"] for r in stiff], ".3g")
    _quoted(f"(errors of\n  {errors} m, torques saturated nearly all the time)")
    assert min(r["saturation_fraction"] for r in stiff) > 0.99
    lost = [circle[40.0, "simplified", f, ts]["error_rms_window"] for f in FEEDBACKS for ts in (0.02, 0.04)]
    assert min(lost) > 0.4  # "loses the circle": the radius is 1 m
    _quoted(f"({circle[40.0, 'simplified', 'ideal', 0.02]['error_rms_window']:.3g} m at 20 ms with the true state)")
    kept = [liss[40.0, "simplified", f, ts]["error_rms_window"] for f in FEEDBACKS for ts in GAIN_PERIODS]
    _quoted(f"the simplified plant within\n  {_span(kept, '.3g')} m")
    kept = [liss[40.0, "full", f, ts]["error_rms_window"] for f in FEEDBACKS for ts in GAIN_PERIODS]
    _quoted(f"and the full plant within {_span(kept, '.3g')} m")
    fast, slow = envelope["circle", 0.01, "full", "ideal"], envelope["circle", 0.04, "full", "ideal"]
    _quoted(f"before the window opens ({fast[10.0, 12.0]:.2f} rad in 10–12 s)")
    _quoted(f"({slow[10.0, 12.0]:.2f} rad in 10–12 s, {slow[18.0, 20.0]:.2f} rad only in 18–20 s)")
    window = [circle[10.0, "full", "ideal", ts]["error_rms_window"] for ts in (0.04, 0.01)]
    _quoted(f"lower ({window[0]:.3g} m against {window[1]:.3g} m)")
    odometry = envelope["circle", 0.04, "full", "odometry"]
    shown = [odometry[span] for span in SERIES_SPANS]
    _quoted(f"it stays at\n  {_span(shown, '.2f')} rad up to the reference's stop")
    _quoted(f"hence {circle[10.0, 'full', 'odometry', 0.04]['error_rms_window']:.3g} m here")
    _quoted(f"(full.toml's ideal encoders: {full['full', 'odometry', 0.04]['error_rms_window']:.3g} m)")
    long = [liss[10.0, "full", "ideal", ts]["error_rms_window"] for ts in (0.04, 0.01)]
    _quoted(f"({long[0]:.3g} m against {long[1]:.3g} m with the true state)")
    shares = {k: {(a, b): s for a, b, s in r["metrics"]["torque_reversal_spans"]} for k, r in series.items()}
    early = [shares["circle", 0.04, "full", "ideal"][span] for span in REVERSAL_SPANS if span[1] <= 12]
    _quoted(f"state, {_span(early, '.2f')} of the samples reverse in the spans from 2 to 12 s")
    late = {f"{shares['circle', 0.04, 'full', 'ideal'][span]:.2f}" for span in REVERSAL_SPANS if span[0] >= 18}
    assert len(late) == 1
    _quoted(f"and {late.pop()} from 18 s on")
    lasting = [shares["circle", 0.04, "full", "odometry"][span] for span in REVERSAL_SPANS if span[0] >= 6]
    _quoted(f"the alternation lasts ({_span(lasting, '.2f')} from 6 s on)")
    calm = [s for k, r in shares.items() if k[1:] == (0.01, "full", "ideal") for s in r.values() if s is not None]
    _quoted(f"at most {max(calm):.2f} of the samples reverse")
    # "the recording grid (gains.toml's 10 ms grid gives full.toml's number)", as the text shows it
    same = circle[10.0, "full", "ideal", 0.04]["error_rms_window"], full["full", "ideal", 0.04]["error_rms_window"]
    assert f"{same[0]:.3g}" == f"{same[1]:.3g}"
    _quoted(f"{same[1]:.3g} m at 40 ms here as in `full.toml`")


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


def test_the_prediction_tables_are_the_sweeps_tables() -> None:
    for name, text in predicted_tables().items():
        assert _block(name) == text, name


def test_every_number_the_prediction_text_quotes() -> None:
    """Where the loop follows linear theory and where it leaves it: each number from the sweeps' tables."""
    delay, odometry, full = _rows("delay"), _rows("odometry"), _full()
    enc = {
        (r["controller.encoder_counts"], r["controller.velocity_estimator"], r["controller.Ts"]): r
        for r in _rows("encoders")
    }
    liss, circle = _gains("lissajous"), _gains("gains")
    assert {f.stem for f in (DOCS / "study").glob("*.toml")} == set(SWEEPS)
    every = [r for name in SWEEPS for r in _rows(name)]
    assert all(r[NOTE] is not None for r in every)  # every sweep ran with --predict
    # follows: true-state feedback on the Lissajous figure, with delay
    assert len(delay) == 10
    _quoted(f"|simulated/predicted − 1| ≤ {max(abs(_ratio(r) - 1) for r in delay):.1e}")
    true_state = [liss[k0, "simplified", "ideal", ts] for k0, _ in GAINS for ts in GAIN_PERIODS]
    assert len(true_state) == 9
    _quoted(f"(three\n  gain pairs, Ts = 10–40 ms) agree within {max(abs(_ratio(r) - 1) for r in true_state):.1e}")
    assert not any(r[SATURATES] for r in delay + true_state)  # "the linear loop's torques stay within u_max"
    _quoted(f"runs saturate at most {max(r['saturation_fraction'] for r in delay + true_state) * 100:.2f} % of their")
    _quoted(f"agrees within a factor of {_span([_ratio(r) for r in odometry], '.2f')} (`odometry.toml`)")
    # leaves: 4096 counts/rev where the linear loop's torques stay within u_max
    fine = [enc[4096, "backward", ts] for ts in PERIODS if not enc[4096, "backward", ts][SATURATES]]
    assert [r["controller.Ts"] for r in fine] == [0.01, 0.02, 0.04]
    _quoted(f"the co-simulation is {_span([_ratio(r) for r in fine], '.2f')}× the prediction on the circle (10–40 ms)")
    paper = [liss[10.0, "simplified", "odometry", ts] for ts in GAIN_PERIODS]
    assert not any(r[SATURATES] for r in paper)
    _quoted(f"{_span([_ratio(r) for r in paper], '.2f')}× on the Lissajous figure at the paper's gains")
    assert max(paper, key=_ratio)["controller.Ts"] == 0.01
    assert max(fine, key=_ratio)["controller.Ts"] == 0.01  # "the factor is largest at 10 ms"
    at_10 = [_ratio(liss[k0, "simplified", "odometry", 0.01]) for k0, _ in GAINS]
    _quoted(f"at\n  10 ms it is {_span(at_10, '.2f')} over the three gain pairs")
    ideal_10, coarse_10 = (enc[c, "backward", 0.01]["error_rms_window"] for c in (0, 4096))
    _quoted(f"ideal encoders' error at 10 ms is {ideal_10:.3g} m, of {coarse_10:.3g} m")
    _quoted(f"the co-simulation is {_ratio(enc[1024, 'backward', 0.04]):.2f}× the prediction")
    _quoted(f"({_ratio(enc[1024, 'least_squares', 0.04]):.2f}× with the least-squares rate)")
    # leaves: saturation where the linear loop's own torques reach u_max
    starred = {(c, e): [ts for ts in PERIODS if enc[c, e, ts][SATURATES]] for c, e in {k[:2] for k in enc}}
    assert starred[256, "backward"] == list(PERIODS)
    assert starred[1024, "backward"] == [0.002, 0.005, 0.01, 0.02]
    assert starred[4096, "backward"] == [0.002, 0.005]
    assert starred[0, "backward"] == []
    _quoted("reach u_max (`*`) at 256 counts/rev at every period, at\n  1024 counts/rev up to 20 ms and at 4096")
    growing = [enc[256, "backward", ts][PREDICTED] for ts in PERIODS]
    assert growing == sorted(growing)  # "its prediction grows with Ts"
    coarse = [enc[256, "backward", ts] for ts in (0.002, 0.005, 0.01)]
    _quoted(f"the run saturated\n  {_span([r['saturation_fraction'] * 100 for r in coarse], '.3g')} % of its samples")
    _quoted(f"its error is {_span([_ratio(r) for r in coarse], '.0f')}× the prediction")
    start = [enc[0, "backward", ts]["saturation_fraction"] * 100 for ts in PERIODS]
    _quoted(f"saturates {_span(start, '.0f')} % of them, as with ideal encoders")
    # leaves: the full plant
    swinging = [r for r in every if r.get("plant.model") == "full"]
    assert all(r[PREDICTED] is None and "it linearises the simplified plant" in r[NOTE] for r in swinging)
    _quoted(f"All {len(swinging)} full-plant points")
    # leaves: the circle's start in the window
    tail = [full["simplified", "ideal", ts] for ts in PERIODS]
    _quoted(f"the co-simulation's {_span([r['error_rms_window'] for r in tail], '.3g')} m")
    _quoted(f"e^(−2.5 t) from 0.9 m ({0.9 * math.exp(-2.5 * 10):.3g} m at 10 s)")
    assert {f"{r[PREDICTED]:.0e}" for r in tail} == {"1e-15"}
    _quoted("where the prediction\n    is about 1e-15 m (rounding)")
    # K0 = K1 = 2.5: the error dynamics' roots are -1.25 +- 0.97i
    soft = [circle[2.5, "simplified", "ideal", ts] for ts in GAIN_PERIODS]
    _quoted(f"decays as e^(−1.25 t) ({0.9 * math.exp(-1.25 * 10):.3g} m at 10 s)")
    _quoted(f"the co-simulation's {_span([r['error_rms_window'] for r in soft], '.3g')} m at every period")
    assert max(r[PREDICTED] for r in soft) < 1e-14
    ratios = [_ratio(enc[0, "backward", ts]) for ts in PERIODS]
    _quoted(f"with ideal encoders on the circle the co-simulation is\n    {_span(ratios, '.2f')}× the prediction")
    _quoted(f"where on the Lissajous figure it is {_span([_ratio(r) for r in odometry], '.2f')}×")
    lost = [circle[40.0, "simplified", "ideal", ts] for ts in (0.02, 0.04)]
    assert all(r["predicted.stable"] and not r[SATURATES] for r in lost)
    _quoted(f"never reaches the circle: {_span([r['error_rms_window'] for r in lost], '.3g')} m with")
    _quoted(f"saturated at {_span([r['saturation_fraction'] * 100 for r in lost], '.3g')} % of the samples")
    _quoted(f"The prediction is {max(r[PREDICTED] for r in lost):.2g} m.")


def _point(sweep: str, pick: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any], RunConfig]:
    """The committed row of ``sweep`` that ``pick`` names, its study (study.json) and the point's configuration."""
    import json

    (row,) = [r for r in _rows(sweep) if all(r[k] == v for k, v in pick.items())]
    study = json.loads((DOCS / "study" / sweep / "study.json").read_text())["study"]
    base = study["base"]
    parameters = {i: dict(v) for i, v in base["parameters"].items()}
    # the FMUs' named choices as the integers they take
    codes = {**mk_variables.FEEDBACK, **mk_variables.MODELS, **mk_variables.VELOCITY_ESTIMATORS}
    for key, value in pick.items():
        instance, name = key.split(".")
        if name != "Ts":
            parameters.setdefault(instance, {})[name] = codes.get(value, value)
    config = RunConfig(dt=base["dt"], steps={"controller": pick["controller.Ts"]}, parameters=parameters)
    return row, study, config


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
        (
            "gains",
            {
                "controller.Ts": 0.04,
                "controller.feedback": "odometry",
                "plant.model": "full",
                **{"controller.K0_1": 2.5, "controller.K0_2": 2.5, "controller.K1_1": 2.5, "controller.K1_2": 2.5},
            },
        ),
        (
            "lissajous",
            {
                "controller.Ts": 0.04,
                "controller.feedback": "odometry",
                "plant.model": "full",
                **{"controller.K0_1": 10.0, "controller.K0_2": 10.0, "controller.K1_1": 5.0, "controller.K1_2": 5.0},
            },
        ),
        ("odometry", {"controller.Ts": 0.04}),
    ],
)
def test_a_committed_row_is_what_this_code_gives(fmus: dict[str, Path], sweep: str, pick: dict[str, Any]) -> None:
    row, study, config = _point(sweep, pick)
    # the very configuration and FMUs the row was made with: its digest covers both (and the window, and that
    # the row carries the prediction: every sweep of the study ran with --predict)
    assert NOTE in row
    assert point_digest(fmu_digest(fmus), config.digest(), tuple(study["window"]), predict=True) == row["digest"]
    result = run(config, fmus)
    start, stop = study["window"]
    # the configuration and FMUs are the row's (the digest above); the metrics are numpy's means over the rows,
    # which differ between numpy versions in the last bits (measured on the full plant's row: error_rms
    # 0.18225848375432585 with numpy 2.1.3, the lowest pyproject allows, against ...582 with the newest):
    # within a few ulps
    ulps = {"rel": 4 * 2.0**-52, "abs": 0}
    assert window_rms(result.simulation, config.values(), start, stop) == pytest.approx(row["error_rms_window"], **ulps)
    assert result.metrics["error_rms"] == pytest.approx(row["error_rms"], **ulps)


@pytest.mark.parametrize(
    ("sweep", "pick"),
    [
        ("delay", {"controller.Ts": 0.04, "controller.delay": 0.02}),
        (
            "encoders",
            {"controller.Ts": 0.01, "controller.encoder_counts": 4096, "controller.velocity_estimator": "backward"},
        ),
        (
            "encoders",
            {"controller.Ts": 0.002, "controller.encoder_counts": 256, "controller.velocity_estimator": "backward"},
        ),
        (
            "lissajous",
            {
                "controller.Ts": 0.04,
                "controller.feedback": "odometry",
                "plant.model": "simplified",
                **{"controller.K0_1": 2.5, "controller.K0_2": 2.5, "controller.K1_1": 2.5, "controller.K1_2": 2.5},
            },
        ),
        ("full", {"controller.Ts": 0.01, "controller.feedback": "ideal", "plant.model": "full"}),
    ],
)
def test_a_committed_prediction_is_what_this_code_predicts(sweep: str, pick: dict[str, Any]) -> None:
    """The row's predicted.* columns as the sweep's worker makes them now (``--predict``), from the point's config."""
    from cosim.sweep.predicted import PREDICTED_COLUMNS, point_prediction

    row, study, config = _point(sweep, pick)
    now = point_prediction(config, tuple(study["window"]))
    assert set(now) == set(PREDICTED_COLUMNS)
    for column in PREDICTED_COLUMNS:
        if isinstance(row[column], float):
            # the prediction is deterministic (DOP853 at rtol 1e-12, RK4, LAPACK): another NumPy/SciPy build may
            # move its last digits (the BLAS's order of summation), not the ninth
            assert now[column] == pytest.approx(row[column], rel=1e-9, abs=0), column
        else:  # the note (empty where there is a prediction), the truth values, None where there is no number
            assert now[column] == row[column], column


def _blocks() -> dict[str, str]:
    """The tables of the full plant's later sections, by the name of their marker in docs/study.md."""
    return {**gain_tables(), "series": series_table(), "series-reversals": reversal_table(), **predicted_tables()}


if __name__ == "__main__":  # python tests/test_study.py: writes those tables into docs/study.md after a rerun
    text = TEXT
    for name, table in _blocks().items():
        text, count = re.subn(
            rf"(<!-- table: {name} -->\n).*?(\n<!-- end -->)", lambda m, t=table: m[1] + t + m[2], text, flags=re.S
        )
        assert count == 1, name
    (DOCS / "study.md").write_text(text)
