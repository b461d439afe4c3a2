"""``cosim sweep``: the options, the study they make, and the run from start to exit code.

Exit codes: 0 every gate holds (or there is none); 1 a gate fails (the failing points
are listed); 2 bad input (one line, nothing written), or a machine that cannot hold the
results (a full disk: the rows written so far are kept); 3 the sweep could not run its
points (the FMUs would not build, a worker process would not start, Dask lost a task:
the rows so far are kept, ``--resume`` continues); 128 + N stopped by signal N (the
finished points are in the table; ``--resume`` continues).
"""

from __future__ import annotations

import argparse
import csv
import os
import shlex
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ..errors import ConfigError

__all__ = ["add_parser", "cmd_sweep"]

_DEFAULTS = {"dt": 0.01, "exchange": "gauss-seidel"}


def add_parser(sub: Any, once: type[argparse.Action]) -> None:
    """Add ``cosim sweep`` to the sub-command parsers ``sub`` (``once``: an option given at most once)."""
    from ..config import EXCHANGES
    from .spec import METHODS

    p = sub.add_parser(
        "sweep",
        help="run a study: many runs over axes, random draws or a sensitivity design, as a table, gate and figures",
        description="Run a study: a table of runs (points.csv), figures, summary.md; exit 1 if a --fail-if gate fails.",
    )
    p.add_argument("study", nargs="?", default=None, help="a study file (TOML); the options below add to it or win")
    g = p.add_argument_group("axes")
    g.add_argument(
        "--grid",
        action="append",
        default=[],
        metavar="AXIS=VALUES",
        help="an axis of the Cartesian product: a list 0.002,0.005,0.01 or a range START:STOP:COUNT[:log] "
        "(AXIS: INSTANCE.PARAM, controller.Ts, exchange, trajectory; repeatable)",
    )
    g.add_argument(
        "--zip",
        action="append",
        default=[],
        metavar="'AXIS=VALUES AXIS=VALUES'",
        help="axes that vary together (as many values each), separated by spaces; one factor of the product",
    )
    g.add_argument(
        "--draw",
        action="append",
        default=[],
        metavar="PARAM=DIST",
        help="a random parameter: uniform(LOW,HIGH), normal(MEAN,SD[,LOW,HIGH]), lognormal(MEDIAN,SIGMA), "
        "relative: uniform(-10%%,10%%), normal(0%%,5%%), ±10%% (repeatable)",
    )
    g.add_argument("--method", action=once, choices=METHODS[1:], default=None, help="how draws are sampled")
    g.add_argument("--samples", action=once, default=None, help="draws (random), base samples (sobol), trajectories")
    g.add_argument("--seed", action=once, default=None, help="seed of the draws (default 0)")
    r = p.add_argument_group("every point (as cosim run)")
    r.add_argument("--dt", action=once, default=None, help="base step [s] (default 0.01, or what divides every Ts)")
    r.add_argument("--step", action="append", default=[], metavar="INSTANCE=SECONDS", help="an instance's step")
    r.add_argument("--stop-time", action=once, default=None, help="end time [s]")
    r.add_argument("--set", action="append", default=[], metavar="INSTANCE.PARAM=VALUE", help="an FMU parameter")
    r.add_argument("--trajectory", action=once, default=None, help="circle or lissajous")
    r.add_argument("--exchange", action=once, choices=EXCHANGES, default=None, help="gauss-seidel or jacobi")
    o = p.add_argument_group("results and gates")
    o.add_argument("--window", action=once, default=None, metavar="START:STOP", help="[s] of error_rms_window")
    o.add_argument("--metric", action="append", default=[], help="a metric to draw (default error_rms[_window])")
    o.add_argument("--fail-if", action="append", default=[], metavar="GATE", help="e.g. 'error_rms>0.05' (repeatable)")
    o.add_argument("--junit", action=once, default=None, metavar="FILE", help="write JUnit XML, a test per point")
    o.add_argument("--out", action=once, default=None, help="output folder, new or empty (default: results/sweep-*)")
    o.add_argument("--resume", action=once, default=None, metavar="DIR", help="run what the sweep in DIR lacks")
    o.add_argument("--keep-runs", action=once, nargs=0, default=False, help="keep each point's results.csv/metrics")
    o.add_argument("--no-plot", action=once, nargs=0, default=False, help="no figures")
    o.add_argument(
        "--predict",
        action=once,
        nargs=0,
        default=False,
        help="also each point's linear prediction (cosim predict): predicted.* columns, a line in the figures",
    )
    o.add_argument(
        "--predict-factor",
        action=once,
        default=None,
        metavar="F",
        help="summary.md flags the points whose simulated and predicted error differ by more than F (default 2)",
    )
    e = p.add_argument_group("execution")
    e.add_argument("--workers", action=once, default=None, help="local worker processes (default: one per core)")
    e.add_argument("--point-timeout", action=once, default=None, metavar="SECONDS", help="abandon a point after")
    e.add_argument("--recycle", action=once, default=None, metavar="N", help="a fresh worker after N points (200)")
    e.add_argument("--scheduler", action=once, default=None, metavar="ADDRESS", help="run on this Dask scheduler")
    e.add_argument(
        "--fmu", action="append", default=[], metavar="INSTANCE=PATH", help="an FMU of your own for an instance"
    )
    p.set_defaults(func=cmd_sweep)


# -- options to a study ---------------------------------------------------------------------------


def _int(name: str, text: str | None, *, low: int) -> int | None:
    if text is None:
        return None
    try:
        value = int(str(text).strip())
    except ValueError:
        raise ConfigError(f"{name} {text!r} is not an integer") from None
    if value < low:
        raise ConfigError(f"{name} {text!r} must be >= {low}")
    return value


def _seconds(name: str, text: str | None) -> float | None:
    from ..config import parse_number

    if text is None:
        return None
    value = parse_number(name, str(text))
    if not (value > 0 and value < float("inf")):
        raise ConfigError(f"{name} {text!r} must be a finite number > 0")
    return value


def _factor(text: str | None, predict: bool) -> float | None:
    """``--predict-factor``: None without ``--predict``; a finite number > 1 (default 2) with it."""
    from .predicted import DEFAULT_FACTOR

    if not predict:
        if text is not None:
            raise ConfigError(f"--predict-factor {text!r} needs --predict")
        return None
    if text is None:
        return DEFAULT_FACTOR
    try:
        value = float(str(text).strip())
    except ValueError:
        raise ConfigError(f"--predict-factor {text!r} is not a number") from None
    if not (value > 1.0 and value < float("inf")):
        raise ConfigError(f"--predict-factor {text!r} must be a finite number > 1")
    return value


def _carries_prediction(folder: Path) -> bool:
    """Whether the table of the sweep in ``folder`` has the prediction's columns (its header says)."""
    from .predicted import NOTE
    from .table import TABLE

    try:
        with open(folder / TABLE, encoding="utf-8", newline="") as f:
            header = next(csv.reader([f.readline()]), [])
    except (OSError, UnicodeDecodeError):
        return False  # the resume itself says what is wrong with the folder
    return NOTE in header


def _split(option: str, item: str) -> tuple[str, str]:
    name, sep, value = item.partition("=")
    if not sep or not name.strip():
        raise ConfigError(f"{option} {item!r} is not of the form NAME=VALUES")
    return name.strip(), value.strip()


def _once(option: str, name: str, seen: set[str]) -> None:
    """ConfigError if ``name`` was given in ``option`` before (on the command line; it overrides a study file)."""
    if name in seen:
        raise ConfigError(f"{option}: {name} is given twice; give it once")
    seen.add(name)


def _window(text: Any) -> tuple[float, float] | None:
    if text is None:
        return None
    if isinstance(text, list):
        return float(text[0]), float(text[1])
    start, _sep, stop = str(text).partition(":")
    try:
        return float(start), float(stop)
    except ValueError:
        raise ConfigError(f"--window {text!r} is not START:STOP in seconds (e.g. 10:24)") from None


def _base(args: argparse.Namespace, toml: dict[str, Any]) -> tuple[dict[str, Any], bool]:
    """The ``cosim run`` options of every point, as RunConfig data, and whether the base step was given."""
    from ..config import parse_assignment, parse_number, parse_value
    from ..mk_system import MK

    run = dict(toml.get("run", {}))
    dt_raw = args.dt if args.dt is not None else run.get("dt")
    dt = _DEFAULTS["dt"] if dt_raw is None else (parse_number("dt", str(dt_raw)))
    stop_raw = args.stop_time if args.stop_time is not None else run.get("stop_time")
    stop_time = None if stop_raw is None else parse_number("stop time", str(stop_raw))
    exchange = args.exchange or run.get("exchange") or _DEFAULTS["exchange"]
    steps: dict[str, float] = {}
    for instance, value in run.get("step", {}).items():
        steps[str(instance)] = parse_number(f"{instance} step", str(value))
    given_steps: set[str] = set()
    for item in args.step:
        instance, value = _split("--step", item)
        if instance not in MK.names:
            raise ConfigError(f"--step {item!r}: unknown instance {instance!r}; choose one of: {', '.join(MK.names)}")
        _once("--step", instance, given_steps)
        steps[instance] = parse_number(f"{instance} step", value)
    parameters: dict[str, dict[str, Any]] = {}
    for key, value in run.get("set", {}).items():
        instance, name, code = parse_assignment(f"{key}={value}")
        parameters.setdefault(instance, {})[name] = code
    trajectory = args.trajectory if args.trajectory is not None else run.get("trajectory")
    if trajectory is not None:
        parameters.setdefault("controller", {})["trajectory"] = parse_value("controller", "trajectory", str(trajectory))
    given_set: set[str] = set()
    for item in args.set:
        instance, name, code = parse_assignment(item)
        _once("--set", f"{instance}.{name}", given_set)
        if (instance, name) == ("controller", "trajectory") and args.trajectory is not None:
            raise ConfigError(f"--set {item!r}: controller.trajectory is given twice (also by --trajectory)")
        parameters.setdefault(instance, {})[name] = code
    base = {"dt": dt, "stop_time": stop_time, "steps": steps, "parameters": parameters, "exchange": exchange}
    return base, dt_raw is not None


def build_study(args: argparse.Namespace, toml: dict[str, Any], should_stop: Any = None) -> Any:
    """The :class:`~.spec.Study` of the options and the study file (the command line wins)."""
    from ..mk_system import MK
    from .spec import parse_axis, study_from, target

    base, dt_given = _base(args, toml)
    grid: dict[str, Any] = {}
    for name, values in toml.get("grid", {}).items():
        grid[target(name).column] = parse_axis(name, values)
    given_axes: set[str] = set()
    for item in args.grid:
        name, values = _split("--grid", item)
        _once("--grid", target(name).column, given_axes)
        grid[target(name).column] = parse_axis(name, values)
    zips = [[parse_axis(name, values, zipped=True) for name, values in group.items()] for group in toml.get("zip", [])]
    for item in args.zip:
        parts = item.split()
        if len(parts) < 2:
            raise ConfigError(f"--zip {item!r} needs two or more AXIS=VALUES separated by spaces")
        zips.append([parse_axis(*_split("--zip", part), zipped=True) for part in parts])
    draws_text: dict[str, str] = {str(k): str(v) for k, v in toml.get("draw", {}).items()}
    given_draws: set[str] = set()
    for item in args.draw:
        name, text = _split("--draw", item)
        _once("--draw", target(name).column, given_draws)
        draws_text[name] = text
    draws = []
    if draws_text:
        from .sampling import parse_draw
    for name, text in draws_text.items():
        tgt = target(name)
        if tgt.kind != "parameter" or tgt.instance is None or tgt.parameter is None:
            raise ConfigError(f"--draw {name}: only an FMU parameter can be drawn")
        var = MK.component(tgt.instance).variable(tgt.parameter)
        assert var is not None
        if var.type != "Real" or var.choices is not None:
            raise ConfigError(f"--draw {name}: only a Real parameter can be drawn ({name} is {var.type})")
        nominal = base["parameters"].get(tgt.instance, {}).get(tgt.parameter, var.start)
        if tgt.parameter in base["parameters"].get(tgt.instance, {}):
            raise ConfigError(f"{name} is drawn and --set {name} is given too; give one")
        draws.append(parse_draw(tgt.column, text, float(nominal), variable=var))
    sample = dict(toml.get("sample", {}))
    method = args.method or sample.get("method")
    samples = _int("--samples", args.samples if args.samples is not None else sample.get("samples"), low=1)
    seed = _int("--seed", args.seed if args.seed is not None else sample.get("seed"), low=0) or 0
    window = _window(args.window if args.window is not None else toml.get("window"))
    name = str(toml.get("name") or (Path(args.study).stem if args.study else "sweep"))
    if not name.isprintable():
        name = repr(name)
    return study_from(
        base,
        dt_given=dt_given,
        grid=list(grid.values()),
        zips=zips,
        draws=draws,
        method=method,
        samples=samples,
        seed=seed,
        window=window,
        name=name,
        should_stop=should_stop,
    )


def _fmus(items: Sequence[str]) -> dict[str, Path] | None:
    from ..mk_system import MK

    if not items:
        return None
    given: dict[str, Path] = {}
    for item in items:
        instance, value = _split("--fmu", item)
        if instance not in MK.names:
            raise ConfigError(f"--fmu {item!r}: unknown instance {instance!r}; choose one of: {', '.join(MK.names)}")
        path = Path(value)
        if not path.is_file():
            raise ConfigError(f"--fmu {item!r}: {value!r} is not a file")
        _once("--fmu", instance, set(given))
        _check_fmu(item, instance, path)
        given[instance] = path.resolve()
    return given


def _check_fmu(item: str, instance: str, path: Path) -> None:
    """ConfigError unless ``path`` is an FMU with every variable the system connects on ``instance``."""
    from fmpy import read_model_description

    from ..fmu import check_archive
    from ..mk_system import MK

    try:  # before anything is read: an entry that would extract outside its folder (the workers refuse it too)
        check_archive(path)
    except ConfigError as err:
        raise ConfigError(f"--fmu {item!r}: {err.reason}; refused") from None
    try:
        md = read_model_description(str(path))
    except Exception as err:  # fmpy raises what zipfile and lxml raise: a bad zip, no modelDescription.xml, ...
        detail = " ".join(str(err).split())[:200]
        raise ConfigError(f"--fmu {item!r}: not an FMU that can be read ({type(err).__name__}: {detail})") from None
    if md.coSimulation is None:
        raise ConfigError(f"--fmu {item!r}: {md.modelName} is not a co-simulation FMU")
    declared = {v.name: v.causality for v in md.modelVariables}
    for connection in MK.connections:
        for end, causality in ((connection.source, "output"), (connection.target, "input")):
            owner, _, variable = end.partition(".")
            if owner == instance and declared.get(variable) != causality:
                raise ConfigError(
                    f"--fmu {item!r}: {md.modelName} has no {causality} {variable}, which the system connects "
                    f"({connection.source} -> {connection.target}); is it the {instance}'s FMU?"
                )


def _default_out() -> Path:
    from ..results import default_names

    return next(p for p in default_names(Path("results"), "sweep") if not p.exists())


#: The options that make the study (what --resume checks); --fail-if and --metric only judge and draw it.
_SPEC_OPTIONS = (
    *("grid", "zip", "draw", "method", "samples", "seed", "dt", "step", "stop_time", "set", "trajectory"),
    *("exchange", "window"),
)
_REPORT_OPTIONS = ("metric", "fail_if")


def replay_args(argv: Sequence[str], study: str | None) -> list[str]:
    """``argv`` (after ``sweep``) without what names the folder and the study file (its text is kept instead)."""
    out: list[str] = []
    skip = False
    for item in argv:
        if skip:
            skip = False
            continue
        if item in ("--out", "--resume"):
            skip = True
            continue
        if item.startswith(("--out=", "--resume=")):
            continue
        if study is not None and item == study:
            study = None
            continue
        out.append(item)
    return out


def cmd_sweep(args: argparse.Namespace, caught: list[int]) -> int:
    """``cosim sweep`` (see the module's docstring for the exit codes)."""
    from ..build import BuildError
    from ..master import Interrupted
    from .cluster import ClusterError
    from .worker import WorkerDied

    try:
        return _sweep(args, caught)
    except ConfigError as err:
        _error(f"cosim sweep: error: {err}")
        return 2
    except BuildError as err:
        _error(f"cosim sweep: error: {err}")
        return 2 if err.environment else 3
    except Interrupted as err:  # while making the points: nothing written
        signum = caught[0] if caught else 2
        _error(f"cosim sweep: interrupted by signal {signum} ({err}); nothing written")
        return 128 + signum
    except (WorkerDied, ClusterError) as err:  # no point's doing: a worker that cannot start, a task Dask lost
        _error(f"cosim sweep: error: {err}; the finished points are in the table, --resume continues")
        return 3
    except OSError as err:  # a full disk, a folder removed under us: the rows written so far stay
        where = f" ({err.filename})" if err.filename else ""
        _error(
            f"cosim sweep: error: {err.strerror or err}{where}; the rows written so far are kept "
            "(cosim sweep --resume continues)"
        )
        return 2


def _junit_path(text: str, out: Path) -> Path:
    """The ``--junit`` file: in a folder that exists or in the output folder, and none of the sweep's own files."""
    import os.path

    from .driver import OWN_FILES

    junit = Path(text)
    if not text or junit.is_dir():
        raise ConfigError(f"--junit {text!r}: give a file")
    parent = Path(os.path.abspath(junit.parent))
    inside = parent == Path(os.path.abspath(out))
    if inside and (junit.name in OWN_FILES or junit.suffix == ".png"):
        raise ConfigError(f"--junit {text!r} is a file the sweep writes itself; give another name")
    if not inside and not parent.is_dir():
        raise ConfigError(f"--junit {text!r}: its folder {str(parent)!r} does not exist")
    if parent.is_dir() and not os.access(parent, os.W_OK | os.X_OK):
        raise ConfigError(f"--junit {text!r}: its folder {str(parent)!r} cannot be written")
    return junit


def _parse_again(argv: list[str]) -> argparse.Namespace:
    from ..cli import _build_parser

    return _build_parser().parse_args(["sweep", *argv])


def _given_spec(args: argparse.Namespace) -> bool:
    return args.study is not None or any(getattr(args, name) not in (None, [], False) for name in _SPEC_OPTIONS)


def _sweep(args: argparse.Namespace, caught: list[int]) -> int:
    from ..build import ensure_fmus
    from ..mk_metrics import METRIC_NAMES
    from .driver import Progress, SweepFolder, finish, read_study_file, run_sweep
    from .gates import parse_gate
    from .spec import load_toml

    if args.resume is not None and args.out is not None:
        raise ConfigError("give --out for a new sweep or --resume for one to continue, not both")
    toml_text: str | None = None
    replay_argv = replay_args(getattr(args, "argv", []), args.study)
    if args.resume is not None and not _given_spec(args):
        saved = read_study_file(Path(args.resume)).get("replay")
        argv = saved.get("argv") if isinstance(saved, dict) else None
        toml_text = saved.get("toml") if isinstance(saved, dict) else None
        if not (isinstance(argv, list) and all(isinstance(a, str) for a in argv)) or not (
            toml_text is None or isinstance(toml_text, str)
        ):
            raise ConfigError(f"--resume {args.resume!r}: study.json does not say how the sweep was made")
        replay_argv = list(argv)
        try:
            again = _parse_again([*replay_argv, "--resume", args.resume])
        except SystemExit:
            raise ConfigError(f"--resume {args.resume!r}: the options saved in study.json are not valid") from None
        later = (
            *("workers", "point_timeout", "recycle", "scheduler", "fmu", "junit", "keep_runs", "no_plot"),
            *("predict", "predict_factor"),
        )
        for option in (*later, *_REPORT_OPTIONS):
            if getattr(args, option) in (None, [], False):
                setattr(args, option, getattr(again, option))
        for option in _SPEC_OPTIONS:
            setattr(args, option, getattr(again, option))
    toml: dict[str, Any] = {}
    if args.study is not None:
        path = Path(args.study)
        toml = load_toml(path)
        toml_text = path.read_text(encoding="utf-8")  # load_toml read it: it is UTF-8 text
    elif toml_text is not None:
        toml = load_toml(Path(args.resume) / "study.json", toml_text)
    study = build_study(args, toml, lambda: bool(caught))
    if not study.points:
        raise ConfigError("the study has no points")
    metric_names = (
        list(args.metric) or list(toml.get("metrics", [])) or (["error_rms_window"] if study.window else ["error_rms"])
    )
    for metric in metric_names:
        if metric not in METRIC_NAMES:
            raise ConfigError(f"--metric {metric!r} is not a metric; valid: {', '.join(METRIC_NAMES)}")
    if "error_rms_window" in metric_names and study.window is None:
        raise ConfigError("error_rms_window needs --window START:STOP")
    inputs = [axis.name for axis in study.axes]
    gate_texts = [*toml.get("fail_if", []), *args.fail_if]
    gates = [parse_gate(text, [*METRIC_NAMES, "status"], inputs) for text in gate_texts]
    for gate in gates:
        if gate.metric == "error_rms_window" and study.window is None:
            raise ConfigError(f"--fail-if {gate.text!r}: error_rms_window needs --window START:STOP")
        for point in study.points:  # a condition that cannot judge these inputs (exchange<3): now, not at the end
            gate.applies({"point": point.index, "name": point.name, **point.inputs})
    if study.window is not None:
        for point in study.points:
            stop = point.config.resolved_stop_time
            if study.window[0] >= stop:
                raise ConfigError(
                    f"--window {study.window[0]:g}:{study.window[1]:g} starts at or after the stop time {stop:g} s "
                    f"of point {point.name}; error_rms_window would have no rows"
                )
    if args.resume is not None and not args.predict and _carries_prediction(Path(args.resume)):
        args.predict = True  # a table that carries the prediction keeps it (a resume that added it, resumed)
    predict_factor = _factor(args.predict_factor, bool(args.predict))
    workers = _int("--workers", args.workers, low=1) or (os.cpu_count() or 1)
    timeout = _seconds("--point-timeout", args.point_timeout)
    recycle = _int("--recycle", args.recycle, low=1) or 200
    resume = args.resume is not None
    if args.out is not None and not str(args.out):
        raise ConfigError("--out '' is empty; give a folder")
    out = Path(args.resume) if resume else (Path(args.out) if args.out is not None else _default_out())
    junit = None if args.junit is None else _junit_path(args.junit, out)
    replay = {"argv": replay_argv, "toml": toml_text}
    sweep_folder = SweepFolder(out, study, replay, resume=resume)
    fmus = _fmus(args.fmu) or {}
    if len(fmus) < 2:
        built = ensure_fmus()
        fmus = {**built, **fmus}
    if args.scheduler is not None:
        from .cluster import DaskExecutor

        executor: Any = DaskExecutor(args.scheduler, fmus, point_timeout=timeout, recycle_after=recycle)
        where = f"on {args.scheduler}"
    else:
        from .local import LocalExecutor

        executor = LocalExecutor(fmus, workers=workers, point_timeout=timeout, recycle_after=recycle)
        where = f"{workers} local worker{'s' if workers > 1 else ''}"
    try:
        if not resume:
            sweep_folder.create()
    except OSError as err:
        close = getattr(executor, "close", None)
        if close is not None:
            close()
        raise ConfigError(f"--out {str(out)!r} cannot be written: {err.strerror or err}; nothing written") from None
    stopped = lambda: bool(caught)  # noqa: E731
    progress = Progress(sys.stderr)
    start = time.monotonic()
    named = "" if study.name == "sweep" else f"{study.name}: "
    points = f"{len(study.points)} point{'s' if len(study.points) != 1 else ''}"
    _say(f"cosim sweep: {named}{points}, dt = {study.base['dt']:g} s, {where}; writing {out}/")
    try:
        outcome = run_sweep(
            study,
            sweep_folder,
            fmus,
            executor,
            keep_runs=bool(args.keep_runs),
            predict=bool(args.predict),
            should_stop=stopped,
            on_progress=progress,
        )
    finally:
        progress.close()
        close = getattr(executor, "close", None)
        if close is not None:
            close()
    elapsed = time.monotonic() - start
    if outcome.stopped:
        signum = caught[0] if caught else 2
        _error(
            f"cosim sweep: stopped by signal {signum}: {len(outcome.rows)} of {len(study.points)} points are in "
            f"{out / 'points.csv'}; cosim sweep --resume {shlex.quote(str(out))} runs the rest"
        )
        return 128 + signum
    finish(
        study,
        sweep_folder,
        outcome,
        gates=gates,
        metrics=metric_names,
        plot=not args.no_plot,
        junit=junit,
        predict_factor=predict_factor,
    )
    if caught:  # while drawing or writing the reports: every point is in the table; some reports may be missing
        _error(f"cosim sweep: stopped by signal {caught[0]} after every point was written to {out / 'points.csv'}")
        return 128 + caught[0]
    counts: dict[str, int] = {}
    for row in outcome.rows:
        counts[row["status"]] = counts.get(row["status"], 0) + 1
    shown = ", ".join(f"{n} {status}" for status, n in counts.items())
    files = sorted({p.name for p in out.iterdir()})
    _say(
        f"cosim sweep: {len(outcome.rows)} points ({shown}); {outcome.ran} run now in {elapsed:.1f} s"
        + (f", {outcome.kept} kept from before" if outcome.kept else "")
        + f"\n  written to {out}/ ({', '.join(files)})"
    )
    if any(row["status"] != "ok" for row in outcome.rows) and not gates:
        _error("cosim sweep: warning: some points did not finish ok (see points.csv); no --fail-if gate judges them")
    if outcome.failures:
        _say(f"cosim sweep: {len(outcome.failures)} gate failure(s):")
        for failure in outcome.failures[:50]:
            _say(f"  FAIL {failure}")
        if len(outcome.failures) > 50:
            _say(f"  ... and {len(outcome.failures) - 50} more (summary.md)")
        return 1
    if gates:
        _say(f"cosim sweep: all {len(gates)} gate(s) hold on every point")
    return 0


def _say(text: str) -> None:
    from ..cli import _say as say

    say(text)


def _error(text: str) -> None:
    from ..cli import _error as error

    error(text)
