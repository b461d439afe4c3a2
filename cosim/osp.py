"""The system as an OSP ``OspSystemStructure.xml`` beside its FMUs: ``cosim export osp``.

The folder is what OSP libcosim loads (libcosimpy's
``CosimExecution.from_osp_config_file(folder)``, OSP's cosim-cli ``cosim run folder``):
``OspSystemStructure.xml`` and a copy of each FMU it names, by a relative
``source``.  It says what libcosim's parser reads (``src/cosim/osp_config_parser.cpp``
and the schema it validates against, ``data/xsd/OspSystemStructure.xsd``, libcosim 0.11):

=================================  ==================================================
this project                       ``OspSystemStructure.xml``
=================================  ==================================================
``RunConfig.dt``                   ``BaseStepSize``; ``StartTime`` 0; ``Algorithm`` fixedStep
stop time                          ``EndTime`` and a comment: libcosimpy and OSP's cosim-cli
                                   do not use it (``simulate_until``, ``cosim run -e``)
:class:`cosim.system.Component`    ``Simulators/Simulator name source stepSize``
its communication step             ``stepSize``: read by libcosim as exactly ``n`` base steps
``instance_parameters(name)``      ``InitialValues/InitialValue`` (``Real`` or ``Integer``)
:class:`cosim.system.Connection`   ``Connections/VariableConnection`` (source, then target)
=================================  ==================================================

What libcosim's fixed-step algorithm does differently from our master is said by
:func:`limitations`: it is Jacobi (all simulators step, then the outputs are
transferred), it never looks at an event-driven component's ``t_next`` (the MK
controller's delayed torque release and jittered samples), and it counts time in
whole nanoseconds, truncated (a base step that is not a whole number of them is refused).
"""

from __future__ import annotations

import contextlib
import math
import os
import secrets
import shutil
import xml.etree.ElementTree as ET
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import NoReturn
from urllib.parse import quote

from ._version import __version__
from .config import RunConfig
from .errors import ConfigError
from .system import Component
from .targets import Limitation, xs_number

__all__ = ["CONFIG_FILE", "DEFAULT_OUT", "NAMESPACE", "limitations", "step_size", "structure", "write"]

#: Where ``cosim export osp`` writes without ``--out``: a folder.
DEFAULT_OUT = "MK-osp"
#: The file in the folder that libcosim looks for when given the folder.
CONFIG_FILE = "OspSystemStructure.xml"
#: The namespace of the schema libcosim validates against (its version attribute is fixed at 0.1).
NAMESPACE = "http://opensimulationplatform.com/MSMI/OSPSystemStructure"


def _nanoseconds(seconds: float) -> int:
    """``seconds`` as libcosim's ``to_duration`` makes it: the double ``seconds·1e9`` truncated to an integer."""
    return int(seconds * 1e9)  # std::chrono::duration_cast of duration<double> to nanoseconds: truncation


def _seconds(nanoseconds: int) -> float:
    """The shortest-written double that libcosim reads as exactly ``nanoseconds`` (``n/1e9`` may truncate to n - 1)."""
    seconds = nanoseconds / 1e9
    while _nanoseconds(seconds) < nanoseconds:
        seconds = math.nextafter(seconds, math.inf)
    return seconds


def step_size(config: RunConfig, name: str) -> float:
    """The ``stepSize`` [s] written for component ``name``: libcosim reads it as its step count times the base step.

    libcosim steps a simulator every ``max(1, step // base)`` base steps, both in
    truncated nanoseconds (``calculate_decimation_factor`` in ``fixed_step_algorithm.cpp``):
    ``n·dt`` itself may lose a nanosecond there (``dt = 7e-05``, ``n = 3``: 209999 ns, every
    2 base steps), so the step is written as the double that reads as ``n·base`` ns exactly.
    """
    n, base = config.step_counts[name], _nanoseconds(config.dt)
    return _seconds(n * base) if base >= 1 and base == config.dt * 1e9 else n * config.dt


def _event_driven(component: Component) -> bool:
    """Whether the master steps ``component`` to its ``t_next`` output (as :mod:`cosim.master` decides)."""
    found = component.variable("t_next")
    return found is not None and found.causality == "output" and found.type == "Real"


def limitations(config: RunConfig) -> list[Limitation]:
    """What libcosim's fixed-step algorithm will do differently from ``cosim run`` with ``config``.

    * ``exchange = "gauss-seidel"``: a warning, libcosim runs it Jacobi; its results
      are those of ``cosim run --exchange jacobi`` with the same options.
    * a ``delay`` or ``jitter`` > 0 of an event-driven component (an output
      ``t_next``: the MK controller): refused, libcosim does not stop at ``t_next``.
    * a component whose step does not divide an event-driven component's (the MK
      plant slower than its controller): refused, our master cuts its steps at the
      ``t_next`` of the other, libcosim holds its inputs over the whole step.
    * a base step that is not a whole number of nanoseconds: refused (the steps are
      written so that libcosim reads each as its number of base steps: :func:`step_size`).
    """
    found: list[Limitation] = []
    system, values = config.system, config.values()
    if config.exchange == "gauss-seidel" and system.connections:
        found.append(
            Limitation(
                "libcosim's fixed-step algorithm is Jacobi (all simulators step, then the outputs are transferred), "
                f"not Gauss-Seidel in the order {', '.join(system.order)}: each input gets its source's output one "
                "step of that source later (the MK plant each torque one controller step later); its results are "
                "those of cosim run --exchange jacobi with the same options"
            )
        )
    for c in system.components:
        if not _event_driven(c):
            continue
        step = config.step_counts[c.name] * config.dt
        delay = values[c.name].get("delay", 0.0)
        if delay > 0.0:
            found.append(
                Limitation(
                    f"{c.name}.delay = {delay!r} s: libcosim steps {c.name} from t_k to t_k + {step!r} s without "
                    "stopping at its t_next, so the torque computed at t_k is released only at the start of its "
                    f"next step and reaches the plant at t_k + 2 x {step!r} s instead of t_k + {delay!r} s",
                    refuse=True,
                )
            )
        jitter = values[c.name].get("jitter", 0.0)
        if jitter > 0.0:
            found.append(
                Limitation(
                    f"{c.name}.jitter = {jitter!r} s: libcosim steps {c.name} on its grid k x {step!r} s without "
                    "stopping at its t_next, so each jittered sample k x Ts + j_k is taken late, at the next grid "
                    "point, with the plant's state there: every sample falls on the grid and the jitter is lost",
                    refuse=True,
                )
            )
    counts = config.step_counts
    for event in filter(_event_driven, system.components):
        for other in system.components:
            if _event_driven(other) or counts[event.name] % counts[other.name] == 0:
                continue
            mine, theirs = counts[other.name] * config.dt, counts[event.name] * config.dt
            found.append(
                Limitation(
                    f"the {other.name} step {mine!r} s does not divide the {event.name} step {theirs!r} s: cosim run "
                    f"cuts the {other.name}'s steps at the {event.name}'s t_next, libcosim does not, so the "
                    f"{other.name} would hold its inputs over each whole {mine!r} s step and miss the "
                    f"{event.name}'s outputs in between",
                    refuse=True,
                )
            )
    base = _nanoseconds(config.dt)
    if base < 1 or base != config.dt * 1e9:
        found.append(
            Limitation(
                f"dt = {config.dt!r} s is not a whole number of nanoseconds: libcosim counts time in integer "
                f"nanoseconds and would step {base} ns, so its times and steps would differ from cosim run's",
                refuse=True,
            )
        )
    return found


def structure(config: RunConfig, sources: Mapping[str, str]) -> ET.Element:
    """The ``OspSystemStructure`` element of ``config``; ``sources`` maps component name to its FMU's file name.

    A file name is written as a relative URI reference (percent-encoded: a space is
    ``%20``), which libcosim resolves against the XML file's own location.
    """
    system, stop = config.system, config.resolved_stop_time
    root = ET.Element("OspSystemStructure", {"xmlns": NAMESPACE, "version": "0.1"})
    text = (
        f" {system.name}: {system.description}.\n"
        f"     Written by cosim export osp (mk-cosim {__version__}) for libcosim's fixed-step algorithm (Jacobi).\n"
        f"     Stop time {stop!r} s: libcosimpy and OSP's cosim-cli do not read EndTime; run to it with\n"
        f"     execution.simulate_until({round(stop * 1e9)}) (libcosimpy, nanoseconds) or cosim run FOLDER -e {stop!r} "
    )
    root.append(ET.Comment(text.replace("--", "- -")))  # XML forbids "--" in a comment
    ET.SubElement(root, "StartTime").text = "0.0"
    ET.SubElement(root, "EndTime").text = xs_number(stop)
    ET.SubElement(root, "BaseStepSize").text = xs_number(config.dt)
    ET.SubElement(root, "Algorithm").text = "fixedStep"
    simulators = ET.SubElement(root, "Simulators")
    for c in system.components:
        step = xs_number(step_size(config, c.name))
        attributes = {"name": c.name, "source": quote(sources[c.name]), "stepSize": step}
        element = ET.SubElement(simulators, "Simulator", attributes)
        given = config.instance_parameters(c.name)
        if given:
            initial = ET.SubElement(element, "InitialValues")
            for name, value in given.items():
                var = c.variable(name)
                assert var is not None  # RunConfig checked it
                item = ET.SubElement(initial, "InitialValue", {"variable": name})
                text = str(int(value)) if var.type == "Integer" else xs_number(float(value))
                ET.SubElement(item, var.type, {"value": text})
    connections = ET.SubElement(root, "Connections")
    for connection in system.connections:
        pair = ET.SubElement(connections, "VariableConnection")
        for end in (connection.source, connection.target):  # libcosim takes the output's end as the source
            instance, _, variable = end.partition(".")
            ET.SubElement(pair, "Variable", {"simulator": instance, "name": variable})
    ET.indent(root)
    return root


def _sources(config: RunConfig, fmus: Mapping[str, Path]) -> tuple[dict[str, str], dict[str, Path]]:
    """Component name to its FMU's file name in the folder, and file name to the FMU to copy there."""
    names: dict[str, str] = {}
    files: dict[str, Path] = {}
    by_path: dict[Path, str] = {}
    for c in config.system.components:
        if c.name not in fmus:
            reason = f"no FMU given; give one for each of: {', '.join(config.system.names)}"
            raise ConfigError(f"fmus: {c.name} has {reason}", instance=c.name, parameter="fmus", reason=reason)
        path = Path(fmus[c.name])
        if not path.is_file():
            reason = f"{str(path)!r} is not a file"
            raise ConfigError(f"fmus: the FMU of {c.name}, {reason}", instance=c.name, parameter="fmus", reason=reason)
        key = path.resolve()
        if key not in by_path:  # one copy of an FMU that several components use (two robots)
            name = path.name if path.name not in files else f"{c.name}-{path.name}"
            by_path[key], files[name] = name, path
        names[c.name] = by_path[key]
    return names, files


def _sibling(out: Path, what: str) -> Path:
    """A new name beside ``out`` that is not taken (``.OUT.1a2b3c4d.WHAT``, OUT cut to 64 characters)."""
    while True:
        candidate = out.parent / f".{out.name[:64]}.{secrets.token_hex(4)}.{what}"  # short: a name may be NAME_MAX long
        if not (candidate.exists() or candidate.is_symlink()):
            return candidate


def write(
    config: RunConfig,
    fmus: Mapping[str, Path],
    out: Path,
    *,
    replace: bool,
    should_stop: Callable[[], bool] | None = None,
) -> Path:
    """Write the folder ``out``: ``OspSystemStructure.xml`` of ``config`` and a copy of each FMU beside it.

    The folder is built as a hidden sibling and renamed into place, so ``out`` is
    whole or not there; with ``replace``, an existing ``out`` (a previous export: an
    ``OspSystemStructure.xml`` and ``.fmu`` files, nothing else; or an empty folder) is
    moved aside, the new one renamed in, then the old one removed.  A symbolic link to
    such a folder is written through (the link stays); a file, a link to anything else
    and a folder with anything else in it are never replaced.

    Parameters
    ----------
    config : RunConfig
        What to export (its system, steps, parameters).
    fmus : mapping
        Component name to its ``.fmu`` (``cosim.build.ensure_fmus()`` for the MK system).
    out : Path
        The folder to write.
    replace : bool
        Replace an existing ``out`` (the CLI's ``--force``).
    should_stop : callable, optional
        Asked just before the result is renamed into place: True stops the write
        (:class:`cosim.master.Interrupted`), and nothing is left of it.

    Returns
    -------
    Path
        ``out``.

    Raises
    ------
    ConfigError
        ``out`` exists and ``replace`` is false, or it is not an export nor an empty folder
        (never replaced), or its parent folder does not exist, or a component has no FMU;
        nothing is written.
    OSError
        The folder or a file could not be written; nothing is left of the attempt.
    """
    out = given = Path(out)
    shown = str(given)

    def refuse(reason: str) -> NoReturn:
        raise ConfigError(f"output folder {shown!r} {reason}", parameter="out", value=shown, reason=reason)

    if out.name in ("", ".", ".."):
        refuse("is not a folder name")
    exists = out.exists() or out.is_symlink()
    if exists and not replace:
        refuse("exists; give --force to replace it")
    if out.is_symlink():
        if not out.is_dir():
            what = "a file" if out.exists() else "nothing"
            refuse(f"is a symbolic link to {what}: not replaced, even with --force")
        out = Path(os.path.realpath(out))  # write through the link: the folder it names is replaced
    if exists and not out.is_dir():
        refuse("is a file, not an export folder: not replaced, even with --force")
    if exists and os.path.ismount(out):  # the export is renamed into place, and a mount point cannot be
        refuse("is a mount point, which cannot be replaced by another folder; give a new folder inside it")
    if exists:
        entries = sorted(p.name for p in out.iterdir())
        if entries and CONFIG_FILE not in entries:
            refuse(f"is a folder with no {CONFIG_FILE} in it: not replaced, even with --force")
        foreign = [n for n in entries if n != CONFIG_FILE and not (n.endswith(".fmu") and (out / n).is_file())]
        if foreign:  # the user's results beside an export: lost with it
            refuse(f"has {foreign[0]!r} in it, which no export writes: not replaced, even with --force")
    if not out.parent.is_dir():
        refuse(f"is in no folder: {str(out.parent)!r} does not exist")
    sources, files = _sources(config, fmus)
    document = ET.ElementTree(structure(config, sources))
    staging = _sibling(out, "partial")
    try:
        os.mkdir(staging)  # the mode the umask gives, as any new folder
    except OSError as err:  # a read-only folder: name the folder asked for, not the hidden staging one
        raise type(err)(err.errno, err.strerror, shown) from None
    try:
        for name in [*files, CONFIG_FILE]:
            try:
                if name == CONFIG_FILE:
                    document.write(staging / CONFIG_FILE, encoding="utf-8", xml_declaration=True)
                else:
                    shutil.copyfile(files[name], staging / name)
            except OSError as err:  # a full disk: name the file being written (copyfile names the one read)
                raise type(err)(err.errno, err.strerror, str(given / name)) from None
        if should_stop is not None and should_stop():
            from .master import Interrupted

            raise Interrupted("before the folder was renamed into place")
        if exists:
            old = _sibling(out, "old")
            os.rename(out, old)
            try:
                os.rename(staging, out)
            except BaseException:
                os.rename(old, out)
                raise
            with contextlib.suppress(OSError):  # written: what is left of the old one is only a hidden name
                if old.is_dir() and not old.is_symlink():
                    shutil.rmtree(old, ignore_errors=True)
                else:
                    old.unlink()
        else:
            os.rename(staging, out)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return given
