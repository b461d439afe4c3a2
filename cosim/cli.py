"""The ``cosim`` command line.

Exit codes: 0 the run finished; 1 the simulation failed (results up to the
failure are written, ``metrics.json`` says ``"status": "failed"``); 2 bad input
(one line on stderr, nothing written).

Not to be confused with OSP's C++ tool of the same name (``cosim run <system>``).
"""

from __future__ import annotations

import argparse
import contextlib
import sys
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, NoReturn

if TYPE_CHECKING:
    from .config import RunConfig
    from .results import OutputFolder

__all__ = ["main"]


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line (and exit code 2)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message}\n")


def _parse_steps(items: Sequence[str]) -> dict[str, float]:
    from .config import INSTANCES, ConfigError, parse_number

    steps = {}
    for item in items:
        instance, sep, value = item.partition("=")
        if not sep:
            raise ConfigError(f"--step {item!r} is not of the form INSTANCE=SECONDS (e.g. controller=0.01)")
        if instance not in INSTANCES:
            raise ConfigError(f"--step {item!r}: unknown instance {instance!r}; choose one of: {', '.join(INSTANCES)}")
        if instance in steps:
            raise ConfigError(f"--step {item!r}: the step of {instance} is given twice")
        steps[instance] = parse_number(f"{instance} step", value)
    return steps


@contextlib.contextmanager
def _signals_as_flag() -> Iterator[list[int]]:
    """While running, SIGTERM and SIGINT only append to a list the master checks before every step.

    Raising from the handler would raise inside whatever Python runs at that
    moment, often an FMU's ``do_step``, which PythonFMU turns into a fatal FMU
    error.  The previous handlers come back afterwards.
    """
    import signal
    import threading

    caught: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield caught
        return
    previous = {
        s: signal.signal(s, lambda number, frame: caught.append(number)) for s in (signal.SIGTERM, signal.SIGINT)
    }
    try:
        yield caught
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)


def cmd_run(args: argparse.Namespace) -> int:
    """``cosim run``: one co-simulation, written to ``--out``."""
    with _signals_as_flag() as caught:
        return _cmd_run(args, caught)


def _cmd_run(args: argparse.Namespace, caught: list[int]) -> int:
    from .build import BuildError
    from .config import ConfigError, RunConfig, parse_assignment, parse_number, parse_value
    from .master import Interrupted
    from .results import OutputFolder

    try:
        parameters: dict[str, dict[str, float | int]] = {}
        if args.trajectory is not None:
            parameters.setdefault("controller", {})["trajectory"] = parse_value(
                "controller", "trajectory", args.trajectory
            )
        for item in args.set:
            instance, name, value = parse_assignment(item)
            if name in parameters.get(instance, {}):
                also = " (or also by --trajectory)" if (instance, name) == ("controller", "trajectory") else ""
                raise ConfigError(f"--set {item!r}: {instance}.{name} is given twice{also}")
            parameters.setdefault(instance, {})[name] = value
        config = RunConfig(
            dt=parse_number("dt", args.dt),
            stop_time=None if args.stop_time is None else parse_number("stop time", args.stop_time),
            steps=_parse_steps(args.step),
            parameters=parameters,
            exchange=args.exchange,
        )
        out = OutputFolder(args.out)
    except ConfigError as err:
        print(f"cosim run: error: {err}", file=sys.stderr)
        return 2
    try:
        if caught:
            raise Interrupted("before the first step")
        return _run_into(config, out, plot=not args.no_plot, should_stop=lambda: bool(caught))
    except ConfigError as err:
        out.discard()
        print(f"cosim run: error: {err}", file=sys.stderr)
        return 2
    except BuildError as err:  # 2: the machine (an FMU folder that cannot be written), 1: the build itself
        out.discard()
        print(f"cosim run: error: {err}", file=sys.stderr)
        return 2 if err.environment else 1
    except Interrupted as err:
        out.discard()
        print(f"cosim run: interrupted by signal {caught[0]} ({err}); nothing written", file=sys.stderr)
        return 128 + caught[0]
    except BaseException:
        out.discard()
        raise


def _run_into(config: RunConfig, out: OutputFolder, *, plot: bool, should_stop: Callable[[], bool]) -> int:
    from .experiment import run
    from .results import metrics_document, write_csv, write_json

    result = run(config, should_stop=should_stop)
    write_csv(out.path / "results.csv", result)
    write_json(out.path / "metrics.json", metrics_document(result))
    if plot:
        from .plots import plot_run

        plot_run(result, out.path / "run.png")
    try:
        target = out.commit()
    except OSError as err:
        print(
            f"cosim run: error: {out.target} changed during the run ({err.strerror}); the results are in {out.path}",
            file=sys.stderr,
        )
        return 1
    m = result.metrics
    stop = config.resolved_stop_time
    print(
        f"cosim run: {config.trajectory}, dt = {config.dt:g} s, stop time = {stop:g} s, "
        f"{config.exchange}: {m['status']}"
    )
    if not result.ok:
        print(f"  failed at t = {m['final_time']:g} s: {m['message']}")
    for key, unit in (
        ("error_rms", "m"),
        ("error_max", "m"),
        ("error_final", "m"),
        ("saturation_fraction", ""),
        ("effort", "N^2.m^2.s"),
    ):
        value = m[key]
        shown = "n/a" if value is None else f"{value:.6g} {unit}".rstrip()
        print(f"  {key:<20}{shown}")
    files = ", ".join(p.name for p in sorted(target.iterdir()))
    print(f"  written to {target}/ ({files})")
    return 0 if result.ok else 1


def _build_parser() -> argparse.ArgumentParser:
    from .config import EXCHANGES

    parser = _Parser(prog="cosim", description="Co-simulation of the MK mobile robot and its controller.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    p = sub.add_parser("run", help="run plant and controller FMUs (the paper's simulation by default)")
    p.add_argument("--dt", default="0.01", help="base step [s] (default 0.01)")
    p.add_argument(
        "--step",
        action="append",
        default=[],
        metavar="INSTANCE=SECONDS",
        help="communication step of one instance, an integer multiple of --dt (repeatable)",
    )
    p.add_argument("--stop-time", default=None, help="end time [s] (default: 32 circle, 256 lissajous)")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="INSTANCE.PARAM=VALUE",
        help="set an FMU parameter before initialisation, e.g. plant.mc=7.5 (repeatable)",
    )
    p.add_argument("--trajectory", default=None, help="circle (12, default) or lissajous (13)")
    p.add_argument(
        "--exchange",
        choices=EXCHANGES,
        default="gauss-seidel",
        help="gauss-seidel: controller first, no delay (default); jacobi: one sample of delay",
    )
    p.add_argument("--out", type=Path, default=None, help="output folder, new or empty (default: results/run-*)")
    p.add_argument("--no-plot", action="store_true", help="do not write run.png")
    p.set_defaults(func=cmd_run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``cosim``; returns the exit code."""
    args = _build_parser().parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
