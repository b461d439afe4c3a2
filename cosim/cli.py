"""The ``cosim`` command line.

Exit codes: 0 the run finished; 1 the simulation failed (results up to the
failure are written, ``metrics.json`` says ``"status": "failed"``); 2 bad input
(one line on stderr, nothing written).

Not to be confused with OSP's C++ tool of the same name (``cosim run <system>``).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, NoReturn

if TYPE_CHECKING:
    from .config import RunConfig
    from .errors import ConfigError
    from .painter import Painter
    from .results import OutputFolder
    from .ssp import SspSystem

__all__ = ["main"]


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line (and exit code 2)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message}\n")


def _parse_steps(items: Sequence[str]) -> dict[str, float]:
    from .config import ConfigError, parse_number
    from .mk_system import MK

    steps = {}
    for item in items:
        instance, sep, value = item.partition("=")
        instance = instance.strip()
        if not sep:
            raise ConfigError(f"--step {item!r} is not of the form INSTANCE=SECONDS (e.g. controller=0.01)")
        if instance not in MK.names:
            raise ConfigError(f"--step {item!r}: unknown instance {instance!r}; choose one of: {', '.join(MK.names)}")
        if instance in steps:
            raise ConfigError(f"--step {item!r}: the step of {instance} is given twice")
        steps[instance] = parse_number(f"{instance} step", value)
    return steps


#: Signals that stop a run: they only set a flag (:func:`_signals_as_flag`).
_STOP_SIGNALS = ("SIGTERM", "SIGINT", "SIGHUP")


@contextlib.contextmanager
def _signals_as_flag(*, restore: bool = True) -> Iterator[list[int]]:
    """While running, SIGTERM, SIGINT and SIGHUP only append to a list the master checks before every step.

    Raising from the handler would raise inside whatever Python runs at that
    moment, often an FMU's ``do_step``, which PythonFMU turns into a fatal FMU
    error.  A signal the parent process set to be ignored stays ignored.  The
    previous handlers come back afterwards, unless ``restore`` is False (the
    program itself: a signal while the interpreter exits must not kill a
    process whose results are complete).
    """
    import signal
    import threading

    caught: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield caught
        return
    previous = {}
    for name in _STOP_SIGNALS:
        signum = getattr(signal, name, None)
        if signum is not None and signal.getsignal(signum) is not signal.SIG_IGN:
            previous[signum] = signal.signal(signum, lambda number, frame: caught.append(number))
    try:
        yield caught
    finally:
        if restore:
            for signum, handler in previous.items():
                signal.signal(signum, handler)


def cmd_run(args: argparse.Namespace, caught: list[int]) -> int:
    """``cosim run``: one co-simulation, written to ``--out``; ``caught`` fills with stop signals."""
    painter = None
    if not args.no_plot and hasattr(os, "fork"):
        # first, before anything heavy is imported: the child imports matplotlib while we simulate
        from .painter import Painter

        painter = Painter()
    try:
        return _cmd_run(args, caught, painter)
    finally:
        if painter is not None:
            painter.cancel()


def _config(args: argparse.Namespace, ssp: SspSystem | None = None) -> RunConfig:
    """The run the options say: from the built-in MK system, or from an SSP (the options given win over it)."""
    from .config import ConfigError, RunConfig, parse_assignment, parse_number, parse_value
    from .mk_system import MK

    system = MK if ssp is None else ssp.system
    given: set[str] = getattr(args, "_given", set())
    base: dict[str, Any] = {} if ssp is None else ssp.settings
    parameters: dict[str, dict[str, float | int]] = {}
    if args.trajectory is not None:
        parameters.setdefault("controller", {})["trajectory"] = parse_value(
            "controller", "trajectory", args.trajectory, system
        )
    for item in args.set:
        instance, name, value = parse_assignment(item, system)
        if name in parameters.get(instance, {}):
            also = " (or also by --trajectory)" if (instance, name) == ("controller", "trajectory") else ""
            raise ConfigError(f"--set {item!r}: {instance}.{name} is given twice{also}")
        parameters.setdefault(instance, {})[name] = value
    dt = parse_number("dt", args.dt) if ssp is None or "dt" in given else base["dt"]
    if ssp is not None and "stop_time" not in given:
        stop_time = base["stop_time"]
    else:
        stop_time = None if args.stop_time is None else parse_number("stop time", args.stop_time)
    args_steps = _parse_steps(args.step)
    steps = {**base.get("steps", {}), **args_steps}
    exchange = args.exchange if ssp is None or "exchange" in given else base["exchange"]
    merged = {i: dict(v) for i, v in base.get("parameters", {}).items()}
    for instance, values in parameters.items():
        merged.setdefault(instance, {}).update(values)
    try:
        return RunConfig(dt=dt, stop_time=stop_time, steps=steps, parameters=merged, exchange=exchange, system=system)
    except ConfigError as err:
        if err.instance is not None and err.parameter == system.step_parameter(err.instance):
            # in the options the user typed: a step parameter is given as the component's step
            raise ConfigError(
                f"{err.target} is the {err.instance}'s step: give it as --step {err.instance}=SECONDS"
            ) from None
        if ssp is not None and ssp.origin(err) is not None:  # a setting the SSD gave, unless an option did
            typed = {"dt": "dt" in given, "stop_time": "stop_time" in given, "step": err.instance in args_steps}
            if not typed.get(err.parameter or "", False):
                raise ConfigError(f"{ssp.where}: {ssp.origin(err)}: {err}") from None
        raise


def _phrased(err: ConfigError) -> str:
    """The error in the options the user typed (the library speaks of an output folder, not ``--out``)."""
    if err.parameter == "out" and err.instance is None and err.reason is not None:
        return f"--out {err.value!r} {err.reason}"
    return str(err)


def _cmd_run(args: argparse.Namespace, caught: list[int], painter: Painter | None) -> int:
    from .config import ConfigError
    from .results import OutputFolder

    with contextlib.ExitStack() as stack:
        try:
            ssp = None
            if args.system is not None:
                from .ssp import open_system

                if not str(args.system):
                    raise ConfigError("SYSTEM '' is empty; give an .ssp archive or a SystemStructure.ssd")
                ssp = stack.enter_context(open_system(Path(args.system)))
            config = _config(args, ssp)
            if args.out is not None and not str(args.out):
                raise ConfigError("--out '' is empty; give a folder (. for the current one)")
            out = OutputFolder(None if args.out is None else Path(args.out))
        except ConfigError as err:
            _error(f"cosim run: error: {_phrased(err)}")
            return 2
        except OSError as err:  # the machine: no room for the SSP's extracted files, ...
            where = f" ({err.filename})" if err.filename else ""
            _error(f"cosim run: error: {err.strerror or err}{where}; nothing written")
            return 2
        if ssp is not None:  # the settings the SSP leaves to defaults, unless the options gave them
            from .ssp import ANNOTATION_TYPE

            given: set[str] = getattr(args, "_given", set())
            said = [
                text for key, text in ssp.defaults.items() if key not in given and not (key == "steps" and args.step)
            ]
            if said:
                _say(f"cosim run: {args.system} has no {ANNOTATION_TYPE} annotation: {'; '.join(said)}")
        return _run_guarded(config, out, args, caught, painter, ssp)


def _run_guarded(
    config: RunConfig,
    out: OutputFolder,
    args: argparse.Namespace,
    caught: list[int],
    painter: Painter | None,
    ssp: SspSystem | None,
) -> int:
    """Run into ``out``; whatever goes wrong, ``out`` is discarded and the error is one line."""
    from .build import BuildError
    from .config import ConfigError
    from .fmu import FmuError
    from .master import Interrupted

    try:
        if caught:
            raise Interrupted("before the first step")
        return _run_into(config, out, plot=not args.no_plot, painter=painter, caught=caught, ssp=ssp)
    except ConfigError as err:
        out.discard()
        bound = None
        if ssp is not None and err.instance is not None and err.parameter is not None:
            bound = ssp.binding(err.instance, err.parameter, config.parameters.get(err.instance, {}).get(err.parameter))
        _error(f"cosim run: error: {_phrased(err) if bound is None else f'{bound}: {err}'}")
        return 2
    except BuildError as err:  # 2: the machine (an FMU folder that cannot be written), 1: the build itself
        out.discard()
        _error(f"cosim run: error: {err}")
        return 2 if err.environment else 1
    except FmuError as err:  # an FMU that passed its check but will not instantiate or initialise
        out.discard()
        _error(f"cosim run: error: {err}")
        return 1
    except Interrupted as err:
        out.discard()
        signum = caught[0] if caught else (getattr(err, "signum", None) or 2)  # 2: SIGINT
        _error(f"cosim run: interrupted by signal {signum} ({err}); nothing written")
        return 128 + signum
    except MemoryError:  # the rows are kept in memory: 8 bytes per column and row
        out.discard()
        _error(f"cosim run: error: not enough memory for the {config.n_steps + 1:,} rows of this run; nothing written")
        return 2
    except OSError as err:  # the machine: no room or no permission for the FMUs' extracted files, ...
        out.discard()
        where = f" ({err.filename})" if err.filename else ""
        _error(f"cosim run: error: {err.strerror or err}{where}; nothing written")
        return 2
    except BaseException:
        out.discard()
        raise


def _run_into(
    config: RunConfig,
    out: OutputFolder,
    *,
    plot: bool,
    painter: Painter | None,
    caught: list[int],
    ssp: SspSystem | None = None,
) -> int:
    from .config import ConfigError
    from .experiment import run
    from .master import Interrupted
    from .metrics import grid_gap
    from .painter import PlotError
    from .results import CommitError, metrics_document, write_csv, write_json

    def stop() -> bool:
        return bool(caught)

    with _Progress(config) as progress:
        result = run(config, None if ssp is None else ssp.fmus, should_stop=stop, progress=progress)
    assert out.path is not None
    document = metrics_document(result)
    if ssp is not None:
        document["system"] = ssp.describe()  # which SSP ran (its FMUs: "fmus", as the archive names them)
    try:
        write_csv(out.path / "results.csv", result, should_stop=stop)
        write_json(out.path / "metrics.json", document)
    except OSError as err:  # a full disk, a folder removed under us, ...
        raise ConfigError(f"cannot write the results to {str(out.target)!r}: {err.strerror}; nothing written") from None
    if stop():
        raise Interrupted("while writing metrics.json")
    if plot:
        try:
            if painter is not None:
                painter.draw(result, out.path / "run.png", should_stop=stop)
            else:
                from .plots import plot_run

                plot_run(result, out.path / "run.png")
        except PlotError as err:  # all or nothing: the figure was asked for
            raise ConfigError(f"{err}; nothing written (--no-plot runs without the figure)") from None
        if stop():
            raise Interrupted("while drawing run.png")
    try:
        target = out.commit()  # the last moment a signal discards the run
    except CommitError as err:  # a file appeared in the folder during the run: it is kept, the run is not
        raise ConfigError(
            f"cannot move the results into {str(out.target)!r}: {err.strerror}; nothing written"
        ) from None
    m = result.metrics
    lines = [
        f"cosim run: {config.resolved()['trajectory']}, dt = {config.dt:g} s, "
        f"stop time = {config.resolved_stop_time:g} s, "
        f"{config.exchange}: {m['status']}"
    ]
    if not result.ok:
        lines.append(f"  failed at t = {m['final_time']:g} s: {m['message']}")
    for key, unit in (
        ("error_rms", "m"),
        ("error_max", "m"),
        ("error_final", "m"),
        ("saturation_fraction", ""),
        ("effort", "N^2.m^2.s"),
    ):
        value = m[key]
        shown = "n/a" if value is None else f"{value:.6g} {unit}".rstrip()
        lines.append(f"  {key:<20}{shown}")
    try:
        files = ", ".join(p.name for p in sorted(Path(target).iterdir()))
    except OSError as err:  # the folder went away after the commit: the run itself is complete
        files = f"not listed: {err.strerror}"
    lines.append(f"  written to {target}/ ({files})")
    _say("\n".join(lines))
    gap = grid_gap(m)
    if gap is not None:
        _error(
            f"cosim run: warning: error_rms is sampled every dt = {m['grid_step']:g} s, coarser than the transient "
            f"it measures: it differs by {100 * gap:.1f} % from the time integral (error_rms_integral); for a "
            "finer grid give a smaller --dt (the controller keeps its period with --step controller=SECONDS)"
        )
    if caught:
        _error(f"cosim run: interrupted by signal {caught[0]} after the results were written to {target}/")
        return 128 + caught[0]
    return 0 if result.ok else 1


class _Stopped(BaseException):
    """A stop signal during ``cosim predict``'s computation (which writes nothing: it is abandoned at once).

    A BaseException, as KeyboardInterrupt: no ``except Exception`` in a library takes it.
    """


@contextlib.contextmanager
def _signals_raise(caught: list[int]) -> Iterator[None]:
    """While in the block, a stop signal (one not ignored) is appended to ``caught`` and raises :class:`_Stopped`.

    For pure computation with nothing to clean up (the prediction: NumPy and SciPy, no FMU), where a
    flag nobody checks would leave Ctrl-C and SIGTERM without effect until the end.
    """
    import signal
    import threading

    if caught:
        raise _Stopped
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def stop(number: int, frame: object) -> None:
        caught.append(number)
        raise _Stopped

    previous = {}
    for name in _STOP_SIGNALS:
        signum = getattr(signal, name, None)
        if signum is not None and signal.getsignal(signum) is not signal.SIG_IGN:
            previous[signum] = signal.signal(signum, stop)
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
    if caught:
        raise _Stopped


def cmd_predict(args: argparse.Namespace, caught: list[int]) -> int:
    """``cosim predict``: what linear sampled-data theory predicts for the run the options describe."""
    import warnings

    import numpy as np

    from .config import ConfigError
    from .sweep.command import _window

    try:
        config = _config(args)
        window = _window(args.window)
        from .predict.config import loop_of, prediction_metrics
        from .predict.robot import predict

        loop = loop_of(config, window)
        if caught:
            _error(f"cosim predict: interrupted by signal {caught[0]}")
            return 128 + caught[0]
        try:
            with _signals_raise(caught), warnings.catch_warnings(), np.errstate(all="ignore"):
                warnings.simplefilter("ignore", RuntimeWarning)  # an overflow in a stiff loop: said in one line below
                prediction = predict(loop)
        except (ValueError, RuntimeError) as err:  # RuntimeError: the nominal motion could not be integrated
            raise ConfigError(str(err)) from None
        except MemoryError:
            raise ConfigError(
                f"not enough memory for the prediction of {loop.reference.period / loop.Ts:,.0f} samples per "
                f"period with dt = {loop.grid_step:g} s (some kB per sample and output point); give a longer "
                "--dt or controller step"
            ) from None
    except _Stopped:
        _error(f"cosim predict: interrupted by signal {caught[0]}")
        return 128 + caught[0]
    except ConfigError as err:
        _error(f"cosim predict: error: {_phrased(err)}")
        return 2
    numbers = prediction_metrics(prediction)
    start, stop = loop.window or (0.0, 0.0)
    if args.json:
        document = {
            "trajectory": config.resolved()["trajectory"],
            "Ts": loop.Ts,
            "delay": loop.delay,
            "jitter": loop.jitter,
            "jitter_distribution": loop.jitter_distribution,
            "feedback": loop.feedback,
            "window": [start, stop],
            "prediction": numbers,
        }
        _say(json.dumps(document, indent=2, allow_nan=False))
        return 0

    def shown(key: str, unit: str) -> str:
        value = numbers[key]
        return "n/a" if value is None else f"{value:.6g} {unit}".rstrip()

    verdict = "stable" if prediction.stable else "UNSTABLE"
    lines = [
        f"cosim predict: {config.resolved()['trajectory']}, Ts = {loop.Ts:g} s, delay = {loop.delay:g} s, "
        + (f"jitter = {loop.jitter:g} s ({loop.jitter_distribution}), " if loop.jitter else "")
        + f"{loop.feedback} feedback, window {start:g}-{stop:g} s: {verdict} (linear theory)",
        f"  {'error_rms':<26}{shown('error_rms', 'm')}",
        f"  {'error_rms_deterministic':<26}{shown('error_rms_deterministic', 'm')}",
        f"  {'error_rms_stochastic':<26}{shown('error_rms_stochastic', 'm')}",
        f"  {'spectral_radius':<26}{shown('spectral_radius', '')} over one period of the reference "
        f"({prediction.samples_per_period} samples; {shown('spectral_radius_per_sample', '')} per sample)",
        f"  {'torque_max':<26}{shown('torque_max', 'N.m')} (u_max {loop.u_max:g} N.m)",
    ]
    if loop.feedback == "odometry":
        lines.insert(
            4, f"  {'rate_error_rms':<26}{shown('rate_error_rms', 'm/s')} (the wheel-rate estimate's, max over wheels)"
        )
    _say("\n".join(lines))
    if prediction.stable and prediction.saturates:
        peak = prediction.torque_max + 3.0 * prediction.torque_sigma  # what `saturates` compares with u_max
        noise = f" + 3 sigma of its noise = {peak:.3g} N.m" if prediction.torque_sigma > 0.0 else ""
        _error(
            f"cosim predict: warning: the linear loop commands {prediction.torque_max:.3g} N.m{noise}, beyond "
            f"u_max = {loop.u_max:g} N.m: the torques saturate, and the prediction does not hold"
        )
    return 0


#: What ``cosim export`` writes: the module in ``cosim`` of each (``write``, ``limitations``, ``DEFAULT_OUT``).
EXPORT_FORMATS = ("ssp", "osp")


def cmd_export(args: argparse.Namespace, caught: list[int]) -> int:
    """``cosim export ssp|osp``: the system configured as ``cosim run`` would run it, for another tool.

    What the target cannot do as configured is a warning on stderr; a limitation that
    changes the results' meaning is refused (exit 2) unless ``--force``.  An existing
    ``--out`` is never replaced without ``--force``.
    """
    import importlib

    from . import build
    from .build import BuildError
    from .config import ConfigError
    from .master import Interrupted
    from .mk_system import check_fmu_settings

    prefix = f"cosim export {args.format}"
    exporter = importlib.import_module(f".{args.format}", __package__)
    try:
        config = _config(args)
        check_fmu_settings(config)
        if args.out is not None and not str(args.out):
            raise ConfigError("--out '' is empty; give a path")
        if args.out is not None and not str(args.out).strip():
            raise ConfigError(f"--out {args.out!r} is blank; give a path")
        if args.format == "ssp" and args.out is not None and str(args.out).endswith(("/", os.sep)):
            raise ConfigError(f"--out {args.out!r} ends in '/', a folder; an SSP is a file: give its name")
        out = Path(exporter.DEFAULT_OUT if args.out is None else args.out)
        if not args.force and (out.exists() or out.is_symlink()):
            raise ConfigError(f"--out {str(out)!r} exists; give --force to replace it")
        limits = exporter.limitations(config)
        refused = [limit.text for limit in limits if limit.refuse]
        if refused and not args.force:  # nothing is written: the one line says why
            raise ConfigError("; ".join(refused) + "; give --force to export anyway, or change the configuration")
        for limit in limits:
            _error(f"{prefix}: warning: {limit.text}")
        if caught:
            _error(f"{prefix}: interrupted by signal {caught[0]}; nothing written")
            return 128 + caught[0]
        fmus = build.ensure_fmus()
        written = exporter.write(config, fmus, out, replace=args.force, should_stop=lambda: bool(caught))
    except Interrupted as err:  # during the build, or before the export was renamed into place
        signum = caught[0] if caught else (getattr(err, "signum", None) or 2)  # 2: SIGINT
        during = " (during the FMU build)" if isinstance(err, build.BuildInterrupted) else ""
        _error(f"{prefix}: interrupted by signal {signum}{during}; nothing written")
        return 128 + signum
    except ConfigError as err:
        _error(f"{prefix}: error: {_phrased(err)}")
        return 2
    except BuildError as err:
        _error(f"{prefix}: error: {err}")
        return 2 if err.environment else 1
    except OSError as err:
        where = f" ({err.filename})" if err.filename else ""
        _error(f"{prefix}: error: {err.strerror or err}{where}; nothing written")
        return 2
    _say(f"{prefix}: wrote {written}")
    return 128 + caught[0] if caught else 0


def cmd_doctor(args: argparse.Namespace, caught: list[int]) -> int:
    """``cosim doctor``: what a non-Python host needs to load the FMUs here, each need checked."""
    from .doctor import main as doctor

    return doctor(args)


def _say(text: str) -> None:
    """Print ``text`` on stdout; a reader that has gone (``| head -1``) or a full stdout is not an error."""
    if sys.stdout is None:
        return
    try:
        print(text, flush=True)
    except (OSError, ValueError):  # EPIPE, ENOSPC (>/dev/full), EIO; a closed file: the results stand
        # Python would complain again when it flushes stdout at exit: point it at /dev/null
        with contextlib.suppress(OSError, ValueError):
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
            os.close(devnull)


def _error(text: str) -> None:
    """One line on stderr (if there is one)."""
    if sys.stderr is not None:
        with contextlib.suppress(OSError):
            print(text, file=sys.stderr, flush=True)


class _Progress:
    """Simulated time, steps per second and ETA on a terminal, for runs longer than a couple of seconds.

    Nothing at all when stdout is not a terminal.  Redrawn at most five times a
    second on one line, which is cleared at the end.
    """

    _QUIET = 2.0  # [s] of wall time before the first report
    _EVERY = 0.2  # [s] between reports

    def __init__(self, config: RunConfig) -> None:
        self._dt, self._n = config.dt, config.n_steps
        self._stop = config.resolved_stop_time
        self._on = sys.stdout is not None and sys.stdout.isatty()
        self._start = self._last = time.monotonic()
        self._shown = False

    def __enter__(self) -> Callable[[int], None] | None:
        return self if self._on else None

    def __call__(self, k: int) -> None:
        now = time.monotonic()
        if now - self._start < self._QUIET or now - self._last < self._EVERY:
            return
        self._last = now
        rate = k / (now - self._start)
        eta = (self._n - k) / rate
        text = f"  t = {k * self._dt:.6g} of {self._stop:g} s, {rate:,.0f} steps/s, ETA {eta:.0f} s"
        sys.stdout.write(f"\r{text:<70}")
        sys.stdout.flush()
        self._shown = True

    def __exit__(self, *exc: object) -> None:
        if self._shown:
            sys.stdout.write("\r" + " " * 70 + "\r")
            sys.stdout.flush()


class _Once(argparse.Action):
    """A scalar option: given twice is an error, like a repeated ``--set``."""

    def __call__(
        self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: Any, option: str | None = None
    ) -> None:
        seen = namespace.__dict__.setdefault("_given", set())
        if self.dest in seen:
            parser.error(f"{option} is given twice; give it once")
        seen.add(self.dest)
        setattr(namespace, self.dest, True if self.nargs == 0 else values)


def _add_run_options(p: argparse.ArgumentParser) -> None:
    """The options that say what one run is: ``cosim run``'s, and ``cosim export``'s."""
    from .config import EXCHANGES

    p.add_argument("--dt", action=_Once, default="0.01", help="base step [s] (default 0.01)")
    p.add_argument(
        "--step",
        action="append",
        default=[],
        metavar="INSTANCE=SECONDS",
        help="communication step of one instance, an integer multiple of --dt (repeatable)",
    )
    p.add_argument("--stop-time", action=_Once, default=None, help="end time [s] (default: 32 circle, 256 lissajous)")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="INSTANCE.PARAM=VALUE",
        help="set an FMU parameter before initialisation, e.g. plant.mc=7.5 (repeatable)",
    )
    p.add_argument("--trajectory", action=_Once, default=None, help="circle (12, default) or lissajous (13)")
    p.add_argument(
        "--exchange",
        action=_Once,
        choices=EXCHANGES,
        default="gauss-seidel",
        help="gauss-seidel: controller first, no delay (default); jacobi: one sample of delay",
    )


def _build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="cosim", description="Co-simulation of the MK mobile robot and its controller.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    p = sub.add_parser("run", help="run plant and controller FMUs (the paper's simulation by default)")
    p.add_argument(
        "system",
        nargs="?",
        default=None,
        help="an SSP archive (.ssp), an unpacked SystemStructure.ssd or the folder that holds one: its system and "
        "settings, which the options given override (default: the built-in MK system)",
    )
    _add_run_options(p)
    p.add_argument("--out", action=_Once, default=None, help="output folder, new or empty (default: results/run-*)")
    p.add_argument("--no-plot", action=_Once, nargs=0, default=False, help="do not write run.png")
    p.set_defaults(func=cmd_run)
    from .sweep.command import add_parser

    add_parser(sub, _Once)
    p = sub.add_parser("export", help="write the system, configured as for cosim run, for another co-simulation tool")
    p.add_argument("format", choices=EXPORT_FORMATS, help="ssp: an SSP 1.0 archive; osp: OspSystemStructure.xml")
    _add_run_options(p)
    p.add_argument(
        "--out",
        action=_Once,
        default=None,
        help="the file (ssp, default MK.ssp) or folder (osp, default MK-osp) to write",
    )
    p.add_argument(
        "--force",
        action=_Once,
        nargs=0,
        default=False,
        help="replace an existing --out that is an export (an SSP; a folder of OspSystemStructure.xml and FMUs), never "
        "another file or folder; and export what the target tool cannot run as configured",
    )
    p.set_defaults(func=cmd_export)
    p = sub.add_parser("predict", help="what linear sampled-data theory predicts for the run the options describe")
    _add_run_options(p)
    p.add_argument(
        "--window",
        action=_Once,
        default=None,
        metavar="START:STOP",
        help="[s] of the predicted RMS error, as a sweep's error_rms_window (default: the reference's second "
        "period, 8:16 circle, 64:128 lissajous)",
    )
    p.add_argument("--json", action=_Once, nargs=0, default=False, help="print the prediction as one JSON object")
    p.set_defaults(func=cmd_predict)
    p = sub.add_parser("doctor", help="check what a non-Python host needs to load the FMUs on this machine")
    p.add_argument(
        "--libpython",
        action=_Once,
        metavar="PATH",
        help="check this shared libpython (one your host uses) instead of this Python's",
    )
    p.add_argument(
        "--json", action=_Once, nargs=0, default=False, help="print the values and checks as one JSON object"
    )
    p.set_defaults(func=cmd_doctor)
    return parser


def _standard_fds() -> None:
    """Give a closed stdin, stdout or stderr ``/dev/null``, so that no file or pipe opened later lands on it."""
    for fd in (0, 1, 2):
        try:
            os.fstat(fd)
        except OSError:
            null = os.open(os.devnull, os.O_RDWR)  # the lowest free descriptor: this one
            if null != fd:
                os.dup2(null, fd)
                os.close(null)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``cosim``; returns the exit code.

    Stop signals only set a flag from here on (see :func:`_signals_as_flag`); as
    the program (``argv`` None) the handlers stay until the process exits.
    """
    with _signals_as_flag(restore=argv is not None) as caught:
        try:
            _standard_fds()
            for stream in (sys.stdout, sys.stderr):  # a path or value that is not valid text is still printed
                if stream is not None and hasattr(stream, "reconfigure"):
                    stream.reconfigure(errors="backslashreplace")
            args = _build_parser().parse_args(argv)
            args.argv = list(sys.argv[1:] if argv is None else argv)[1:]  # after the command: cosim sweep replays it
            return int(args.func(args, caught))
        finally:
            if argv is None:  # the program: Python resets the handlers as it shuts down
                _ignore_stop_signals()


def _ignore_stop_signals() -> None:
    """Ignore stop signals from now on: a finished process exits with its own code, never killed on the way out.

    Python's shutdown sets every signal with a Python handler back to its default
    (``_PySignal_Fini``), so the flag handler would stop protecting the last
    milliseconds; an ignored signal it leaves alone.  (Blocking would hold only
    this thread: a library's worker thread would take the signal.)
    """
    import signal

    for name in _STOP_SIGNALS:
        signum = getattr(signal, name, None)
        if signum is not None:
            with contextlib.suppress(OSError, ValueError):
                signal.signal(signum, signal.SIG_IGN)


if __name__ == "__main__":
    sys.exit(main())
