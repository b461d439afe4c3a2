"""The study: a base run, the axes it varies, random draws, and the points they make.

A study comes from the command line (``--grid``, ``--zip``, ``--draw``) and/or a
TOML file (:func:`load_toml`); the command line wins where both give the same
option.  Every ``cosim run`` option (``--dt``, ``--step``, ``--stop-time``,
``--set``, ``--trajectory``, ``--exchange``) applies to every point.

Axis names
    ``INSTANCE.PARAM`` (any FMU parameter, e.g. ``controller.encoder_counts``,
    named choices by name), ``controller.Ts`` (the controller's period, which is
    its communication step), ``exchange`` and ``trajectory``.

Axis values
    ``0.002,0.005,0.01`` (a list), ``START:STOP:COUNT`` (linear, both ends
    included) or ``START:STOP:COUNT:log`` (log-spaced); in TOML a list, or a
    range as text.

The base step stays fixed across a sweep, so every point's metrics are sampled on
the same grid: sweeping the controller's period changes only the controller's
step.  Without ``--dt``, the base step is the largest that divides every period
of the axis and the default 0.01 s (``0.002, 0.005, 0.01`` → 0.001 s).
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import Any

from ..config import EXCHANGES, RunConfig, check_value, parse_number, parse_value
from ..errors import ConfigError
from ..mk_system import MK
from .axes import Axis

__all__ = ["MAX_POINTS", "METHODS", "Point", "Study", "Target", "load_toml", "parse_axis", "study_from"]

#: How the draws are sampled: none (a grid only), Monte Carlo, SALib's Sobol' or Morris design.
METHODS = ("grid", "random", "sobol", "morris")
_DEFAULT_DT = 0.01
_MIN_DT = 1e-6  # [s] a smaller common base step means the periods have no usable common grid
#: The most points a study may have: making one point's configuration takes about 0.3 ms, so 10^5 take
#: half a minute before the first run (and at 0.1 s a run, the sweep itself some hours on two cores).
MAX_POINTS = 100_000


@dataclass(frozen=True)
class Target:
    """What an axis name sets: an FMU parameter, an instance's step, the exchange or the trajectory."""

    column: str  # the table's column: "controller.encoder_counts", "controller.Ts", "exchange", "trajectory"
    kind: str  # "parameter", "step", "exchange"
    instance: str | None = None
    parameter: str | None = None


def target(name: str) -> Target:
    """The :class:`Target` of axis ``name``; ConfigError for a name that is none."""
    name = name.strip()
    if name == "exchange":
        return Target("exchange", "exchange")
    if name in ("trajectory", "controller.trajectory"):
        return Target("trajectory", "parameter", "controller", "trajectory")
    instance, dot, parameter = name.partition(".")
    if not dot or instance not in MK.names:
        valid = ", ".join(MK.names)
        raise ConfigError(
            f"{name!r} is not an axis: give INSTANCE.PARAM (instance one of: {valid}), exchange or trajectory",
            parameter=name,
        )
    component = MK.component(instance)
    var = component.variable(parameter)
    if var is None or var.causality != "parameter":
        valid = ", ".join(component.names("parameter"))
        raise ConfigError(
            f"{name} is not a parameter of {component.model}; valid: {valid}", instance=instance, parameter=parameter
        )
    if MK.step_parameter(instance) == parameter:
        return Target(name, "step", instance, parameter)
    return Target(name, "parameter", instance, parameter)


def _clean(value: float) -> float:
    """A computed grid value without its round-off (``0.011500000000000002`` → ``0.0115``)."""
    return float(f"{value:.12g}")


def _range(name: str, text: str) -> tuple[list[float], bool]:
    parts = [p.strip() for p in text.split(":")]
    log = len(parts) == 4 and parts[3].lower() == "log"
    if len(parts) not in (3, 4) or (len(parts) == 4 and parts[3].lower() not in ("log", "lin")):
        raise ConfigError(f"{name}: range {text!r} is not START:STOP:COUNT or START:STOP:COUNT:log", parameter=name)
    numbers = []
    for part in parts[:2]:
        try:
            number = float(part)
        except ValueError:
            number = math.nan
        if not math.isfinite(number):
            raise ConfigError(f"{name}: range {text!r}: {part!r} is not a finite number", parameter=name)
        numbers.append(number)
    start, stop = numbers
    if not (parts[2].isascii() and parts[2].isdigit()) or int(parts[2]) < 1:
        raise ConfigError(f"{name}: range {text!r}: the count {parts[2]!r} must be an integer >= 1", parameter=name)
    count = int(parts[2])
    if count > 100_000:
        raise ConfigError(f"{name}: range {text!r}: a count of {count} is more than 100000 values", parameter=name)
    if count == 1 and start != stop:
        raise ConfigError(f"{name}: range {text!r}: one value between two different ends", parameter=name)
    if log:
        if start <= 0 or stop <= 0:
            raise ConfigError(f"{name}: log range {text!r} needs both ends > 0", parameter=name)
        ratio = math.log(stop / start)
        return [_clean(start * math.exp(ratio * i / max(count - 1, 1))) for i in range(count)], True
    return [_clean(start + (stop - start) * i / max(count - 1, 1)) for i in range(count)], False


def _value(tgt: Target, raw: Any) -> tuple[Any, Any]:
    """``(shown, code)`` of one axis value: shown in the table (a choice by name), code for the configuration."""
    if tgt.kind == "exchange":
        if raw not in EXCHANGES:
            raise ConfigError(
                f"exchange = {raw!r} is not allowed; choose one of: {', '.join(EXCHANGES)}", parameter="exchange"
            )
        return raw, raw
    if tgt.kind == "step":
        number = raw if isinstance(raw, float | int) and not isinstance(raw, bool) else None
        if number is None:
            number = parse_number(tgt.column, str(raw))
        if not (math.isfinite(number) and number > 0):
            raise ConfigError(f"{tgt.column} = {raw!r} is not allowed: it must be a finite number > 0")
        return float(number), float(number)
    assert tgt.instance is not None
    assert tgt.parameter is not None
    choices = MK.named_choices().get((tgt.instance, tgt.parameter))
    if isinstance(raw, str):
        code = parse_value(tgt.instance, tgt.parameter, raw)
    elif isinstance(raw, bool):
        raise ConfigError(f"{tgt.column} = {raw!r} is not a number", instance=tgt.instance, parameter=tgt.parameter)
    else:
        code = raw
    var = MK.component(tgt.instance).variable(tgt.parameter)
    assert var is not None
    if var.type == "Integer" and isinstance(code, float) and code.is_integer():
        code = int(code)
    code = check_value(tgt.instance, tgt.parameter, var.type, code)
    from fmu_src.mk_variables import limit_problem

    problem = limit_problem(var, code)
    if problem is not None:
        raise ConfigError(
            f"{tgt.instance}.{problem.message}", instance=tgt.instance, parameter=tgt.parameter, value=code
        )
    if choices is not None:
        names = [n for n, c in choices.items() if c == code]
        return (names[0] if names else code), code
    return code, code


def parse_axis(name: str, values: str | Sequence[Any], *, zipped: bool = False) -> tuple[Axis, tuple[Any, ...]]:
    """The axis ``name`` with ``values`` (text as on the command line, or a TOML list): ``(axis, codes)``.

    The axis holds the values as the table shows them; the codes are what each point sets.
    A value given twice is an error, except on a ``zipped`` axis (where the group's
    combinations must differ, which :func:`study_from` checks).
    """
    tgt = target(name)
    log = False
    raws: list[Any]
    if isinstance(values, str):
        text = values.strip()
        if not text:
            raise ConfigError(f"{tgt.column}: no values; give a list (1,2,3) or a range START:STOP:COUNT")
        if ":" in text and tgt.kind in ("parameter", "step") and not _is_choice(tgt):
            raws, log = _range(tgt.column, text)
        else:
            raws = [p.strip() for p in text.split(",")]
            if any(not p for p in raws):
                raise ConfigError(f"{tgt.column}: {text!r} has an empty value; give a comma-separated list")
    elif isinstance(values, Sequence):
        raws = list(values)
        if not raws:
            raise ConfigError(f"{tgt.column}: an empty list of values")
    else:
        raise ConfigError(f"{tgt.column}: {values!r} is neither a list nor a range")
    pairs = [_value(tgt, raw) for raw in raws]
    codes = tuple(c for _, c in pairs)
    if not zipped and len(set(map(repr, codes))) != len(codes):
        raise ConfigError(f"{tgt.column}: a value is given twice in {values!r}")
    return Axis(tgt.column, tuple(s for s, _ in pairs), log=log, kind="zip" if zipped else "grid"), codes


def _is_choice(tgt: Target) -> bool:
    return tgt.instance is not None and (tgt.instance, tgt.parameter) in MK.named_choices()


@dataclass(frozen=True)
class Point:
    """One point of a study: its index, unique name, inputs as the table shows them, and its configuration."""

    index: int
    name: str
    inputs: dict[str, Any]
    config: RunConfig


@dataclass(frozen=True)
class Study:
    """A whole study, resolved: every point's configuration is valid (checked when it is made).

    ``base`` are the ``cosim run`` options as :meth:`RunConfig.to_dict` has them (``dt``
    resolved); ``factors`` are the grid axes and zipped groups, the Cartesian product
    of which (first outermost) makes the points; ``draws`` are random parameters,
    ``design`` their values per draw (rows), combined with every grid point.
    """

    base: dict[str, Any]
    factors: tuple[tuple[tuple[Axis, tuple[Any, ...]], ...], ...] = ()
    draws: tuple[Any, ...] = ()  # sampling.Draw
    method: str = "grid"
    samples: int = 0
    seed: int = 0
    window: tuple[float, float] | None = None
    name: str = "sweep"
    design: Any = None  # numpy array (points x draws) or None
    points: tuple[Point, ...] = field(default=(), compare=False)

    @property
    def axes(self) -> list[Axis]:
        """Every axis (grid and zipped, then one ``random`` axis per draw), in table order."""
        axes = [axis for factor in self.factors for axis, _ in factor]
        axes += [Axis(d.name, (), kind="random") for d in self.draws]
        return axes

    def identity(self) -> dict[str, Any]:
        """What makes this study this study (for ``--resume``): base, axes, draws, sampling, window."""
        return {
            "base": self.base,
            "factors": [[[axis.name, list(axis.values), axis.log, axis.kind] for axis, _ in f] for f in self.factors],
            "draws": [d.describe() for d in self.draws],
            "method": self.method,
            "samples": self.samples,
            "seed": self.seed,
            "window": list(self.window) if self.window else None,
        }

    def digest(self) -> str:
        text = json.dumps(self.identity(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()[:16]


def _common_step(periods: Sequence[float]) -> float:
    """The largest step that divides every one of ``periods`` [s] (to 1 ns), or ConfigError."""
    fractions = [Fraction(p).limit_denominator(10**9) for p in periods]
    numerator = 0
    denominator = 1
    for f in fractions:
        denominator = denominator * f.denominator // math.gcd(denominator, f.denominator)
    for f in fractions:
        numerator = math.gcd(numerator, f.numerator * (denominator // f.denominator))
    step = numerator / denominator
    if step < _MIN_DT:
        shown = ", ".join(f"{p:g}" for p in dict.fromkeys(periods))
        raise ConfigError(f"the steps {shown} s have no common base step of 1 µs or more; give --dt")
    return step


def _base_dt(base: Mapping[str, Any], dt_given: bool, factors: Sequence[Sequence[tuple[Axis, tuple[Any, ...]]]]) -> Any:
    if dt_given:
        return base["dt"]
    periods = [float(c) for f in factors for axis, codes in f for c in codes if target(axis.name).kind == "step"]
    if not periods:
        return base["dt"]
    steps = [float(s) for s in base.get("steps", {}).values()]
    return _common_step([*periods, *steps, _DEFAULT_DT])


def study_from(
    base: dict[str, Any],
    *,
    dt_given: bool,
    grid: Sequence[tuple[Axis, tuple[Any, ...]]] = (),
    zips: Sequence[Sequence[tuple[Axis, tuple[Any, ...]]]] = (),
    draws: Sequence[Any] = (),
    method: str | None = None,
    samples: int | None = None,
    seed: int = 0,
    window: tuple[float, float] | None = None,
    name: str = "sweep",
    should_stop: Callable[[], bool] | None = None,
) -> Study:
    """Resolve a study: the base step, the draws' design, and every point's :class:`RunConfig` (checked).

    ``should_stop`` is asked every thousand points (making them takes about 0.3 ms each):
    ``True`` raises :class:`cosim.master.Interrupted`.

    ``base`` is :meth:`RunConfig.to_dict` data; ``dt_given`` says whether the user gave the base step.
    """
    columns = [axis.name for axis, _ in grid] + [axis.name for z in zips for axis, _ in z]
    columns += [d.name for d in draws]
    for column in columns:
        if columns.count(column) > 1:
            raise ConfigError(f"{column} is an axis twice; give each axis once")
    given = base.get("parameters", {})
    for column in columns:
        tgt = target(column)
        if tgt.kind == "step" and tgt.instance in base.get("steps", {}):
            raise ConfigError(f"{column} is an axis and --step {tgt.instance} is given too; give one")
        if tgt.kind == "parameter" and tgt.parameter in given.get(tgt.instance, {}):
            raise ConfigError(f"{column} is an axis and --set {column} is given too; give one")
    for group in zips:
        lengths = {len(codes) for _, codes in group}
        if len(lengths) > 1:
            shown = ", ".join(f"{axis.name} ({len(codes)})" for axis, codes in group)
            raise ConfigError(f"zipped axes vary together and need as many values each: {shown}")
        combinations = list(zip(*(map(repr, codes) for _, codes in group), strict=True))
        if len(set(combinations)) != len(combinations):
            names = ", ".join(axis.name for axis, _ in group)
            raise ConfigError(f"zipped axes {names}: a combination of values is given twice")
    factors = tuple((pair,) for pair in grid) + tuple(tuple(group) for group in zips)
    base = dict(base)
    base["dt"] = _base_dt(base, dt_given, factors)
    method = method or ("random" if draws else "grid")
    if method not in METHODS:
        raise ConfigError(f"method {method!r} is not known; choose one of: {', '.join(METHODS)}")
    design = None
    if draws:
        if method == "grid":
            raise ConfigError("--draw needs --method random, sobol or morris (not grid)")
        if method in ("sobol", "morris") and factors:
            raise ConfigError(f"--method {method} varies only the drawn parameters; give no --grid or --zip with it")
        if samples is None:
            raise ConfigError("--draw needs --samples N")
        from .sampling import design as make_design
        from .sampling import points as design_points

        _check_size(factors, design_points(method, samples, len(draws)) if samples >= 1 else 1)
        design = make_design(draws, method, samples, seed)
    elif method != "grid":
        raise ConfigError(f"--method {method} needs at least one --draw")
    elif samples is not None:
        raise ConfigError("--samples needs at least one --draw")
    if design is None:
        _check_size(factors, 1)
    if window is not None:
        start, stop = window
        if not (math.isfinite(start) and math.isfinite(stop) and 0 <= start < stop):
            raise ConfigError(f"window {start!r}:{stop!r} is not allowed: it needs 0 <= START < STOP")
    study = Study(
        base=base,
        factors=factors,
        draws=tuple(draws),
        method=method,
        samples=samples or 0,
        seed=seed,
        window=window,
        name=name,
        design=design,
    )
    return _with_points(study, should_stop)


def _check_size(factors: Sequence[Sequence[tuple[Axis, tuple[Any, ...]]]], draws: int) -> None:
    """ConfigError if the product of the factors' lengths times ``draws`` is more than :data:`MAX_POINTS`."""
    total = draws
    for factor in factors:
        total *= len(factor[0][1])
    if total > MAX_POINTS:
        sizes = " x ".join([*(str(len(f[0][1])) for f in factors), *([str(draws)] if draws > 1 else [])])
        raise ConfigError(f"the study has {sizes} = {total:,} points, more than {MAX_POINTS:,}; make it smaller")


def _combinations(study: Study) -> list[list[tuple[Axis, Any, Any]]]:
    """Every grid point as ``[(axis, shown, code), ...]`` (one empty point when there are no axes)."""
    per_factor = []
    for factor in study.factors:
        n = len(factor[0][1])
        per_factor.append([[(axis, axis.values[i], codes[i]) for axis, codes in factor] for i in range(n)])
    return [[item for part in combo for item in part] for combo in itertools.product(*per_factor)]


def _assign(data: dict[str, Any], column: str, code: Any) -> None:
    tgt = target(column)
    if tgt.kind == "exchange":
        data["exchange"] = code
    elif tgt.kind == "step":
        assert tgt.instance is not None
        data["steps"][tgt.instance] = code
    else:
        assert tgt.instance is not None
        assert tgt.parameter is not None
        data["parameters"].setdefault(tgt.instance, {})[tgt.parameter] = code


def _shown_float(value: float) -> str:
    """``value`` as ``%g`` shows it, with more digits where six do not give it back (names must be unique)."""
    for digits in range(6, 17):
        text = f"{value:.{digits}g}"
        if float(text) == value:
            return text
    return f"{value:.17g}"


def _point_name(items: Sequence[tuple[str, Any]], draw: int | None) -> str:
    parts = [
        f"{column}={_shown_float(value)}" if isinstance(value, float) else f"{column}={value}"
        for column, value in items
    ]
    if draw is not None:
        parts.append(f"draw {draw}")
    return " ".join(parts) or "base"


def _with_points(study: Study, should_stop: Callable[[], bool] | None = None) -> Study:
    points: list[Point] = []
    draws = [None] if study.design is None else list(range(len(study.design)))
    for combo in _combinations(study):
        for d in draws:
            if should_stop is not None and len(points) % 1000 == 999 and should_stop():
                from ..master import Interrupted

                raise Interrupted(f"while making the points ({len(points) + 1} made)")
            data = json.loads(json.dumps(study.base))
            data.setdefault("steps", {})
            data.setdefault("parameters", {})
            inputs: dict[str, Any] = {}
            for axis, shown, code in combo:
                _assign(data, axis.name, code)
                inputs[axis.name] = shown
            if d is not None:
                for j, draw in enumerate(study.draws):
                    value = float(study.design[d, j])
                    _assign(data, draw.name, value)
                    inputs[draw.name] = value
            name = _point_name([(a.name, s) for a, s, _ in combo], d)
            try:
                config = RunConfig.from_dict(data)
            except ConfigError as err:
                raise ConfigError(f"point {name}: {err}", instance=err.instance, parameter=err.parameter) from None
            points.append(Point(len(points), name, inputs, config))
    object.__setattr__(study, "points", tuple(points))
    return study


# -- TOML -------------------------------------------------------------------------------------------

_TOP_KEYS = ("name", "run", "grid", "zip", "draw", "sample", "window", "metrics", "fail_if")
_RUN_KEYS = ("dt", "stop_time", "step", "set", "trajectory", "exchange")
_SAMPLE_KEYS = ("method", "samples", "seed")


def _unknown(where: str, keys: Sequence[str], known: Sequence[str], path: Path) -> None:
    for key in keys:
        if key not in known:
            raise ConfigError(f"{path}: unknown key {key!r} in {where}; valid: {', '.join(known)}")


def load_toml(path: Path, text: str | None = None) -> dict[str, Any]:
    """Read a study file (or its ``text``, as a resumed sweep saved it); unknown keys and wrong types
    are one-line ConfigErrors naming the file.

    The keys (all optional)::

        name = "circle-encoders"
        window = [10, 24]                    # [s] of error_rms_window
        metrics = ["error_rms_window"]       # drawn in the figures (the first: the one the summary shows)
        fail_if = ["error_rms_window > 0.01 when controller.Ts <= 0.02"]
        [run]                                # every `cosim run` option
        dt = 0.001
        stop_time = 32
        trajectory = "circle"
        exchange = "gauss-seidel"
        step = { plant = 0.001 }
        set = { "controller.feedback" = "odometry" }
        [grid]                               # the Cartesian product, first axis outermost
        "controller.Ts" = [0.002, 0.005, 0.01]
        "controller.encoder_counts" = "0:1024:5"
        [[zip]]                              # a group of axes that vary together, one factor of the product
        "controller.encoder_counts" = [0, 1024]
        "controller.velocity_estimator" = ["backward_difference", "least_squares"]
        [draw]                               # random parameters
        "plant.mc" = "uniform(-10%,10%)"
        [sample]
        method = "random"                    # random, sobol, morris
        samples = 64
        seed = 1
    """
    import sys

    if sys.version_info >= (3, 11):
        import tomllib
    else:  # pragma: no cover
        import tomli as tomllib
    try:
        data = tomllib.loads(Path(path).read_text(encoding="utf-8") if text is None else text)
    except OSError as err:
        raise ConfigError(f"cannot read the study file {str(path)!r}: {err.strerror or err}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path} is not UTF-8 text") from None
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path} is not valid TOML: {err}") from None
    _unknown("the study", list(data), _TOP_KEYS, path)
    for key, kind in (("run", dict), ("grid", dict), ("draw", dict), ("sample", dict), ("zip", list)):
        if key in data and not isinstance(data[key], kind):
            what = "a table" if kind is dict else "an array of tables ([[zip]])"
            raise ConfigError(f"{path}: {key} must be {what}")
    _unknown("[run]", list(data.get("run", {})), _RUN_KEYS, path)
    _unknown("[sample]", list(data.get("sample", {})), _SAMPLE_KEYS, path)
    for group in data.get("zip", []):
        if not isinstance(group, dict) or len(group) < 2:
            raise ConfigError(f"{path}: each [[zip]] must be a table of two or more axes that vary together")
    if "name" in data and not (isinstance(data["name"], str) and data["name"].strip()):
        raise ConfigError(f"{path}: name must be a non-empty string")
    for key in ("samples", "seed"):
        value = data.get("sample", {}).get(key)
        if value is not None and (isinstance(value, bool) or not isinstance(value, int)):
            raise ConfigError(f"{path}: sample.{key} must be an integer")
    method = data.get("sample", {}).get("method")
    if method is not None and not isinstance(method, str):
        raise ConfigError(f"{path}: sample.method must be a string")
    for key in ("metrics", "fail_if"):
        value = data.get(key, [])
        if not (isinstance(value, list) and all(isinstance(v, str) for v in value)):
            raise ConfigError(f"{path}: {key} must be a list of strings")
    window = data.get("window")
    if window is not None and not (
        isinstance(window, list)
        and len(window) == 2
        and all(isinstance(v, int | float) and not isinstance(v, bool) for v in window)
    ):
        raise ConfigError(f"{path}: window must be [START, STOP] in seconds")
    for key in ("set", "step"):
        if key in data.get("run", {}) and not isinstance(data["run"][key], dict):
            raise ConfigError(f"{path}: run.{key} must be a table")
    return data
