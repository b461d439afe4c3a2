"""SSP 1.0: the system as ``cosim run`` would run it, as an archive; and an SSP read back into a run.

:func:`write` (``cosim export ssp``) writes an SSP archive: ``SystemStructure.ssd``
and ``resources/<model identifier>.fmu`` for each FMU.  The SSD declares the
system, every component with a connector for each of its inputs, outputs and
parameters (type and unit), the units (SI base-unit exponents), every
connection, a parameter binding per component with the values the master sets
(``RunConfig.instance_parameters``: the parameters given and the step
parameter, the controller's ``Ts``), inline, and a ``DefaultExperiment`` from 0
to the resolved stop time.

What SSP cannot say is in two annotations of the ``DefaultExperiment``:

``type="org.mk-cosim"`` (namespace :data:`NAMESPACE`, prefix ``mk``)::

    <mk:CoSimulation version="1" baseStep="0.01" exchange="gauss-seidel">
      <mk:Component name="controller" step="0.02" stepParameter="Ts"/>
      <mk:Component name="plant" step="0.01"/>
    </mk:CoSimulation>

the base step ``dt`` [s], the exchange (``gauss-seidel`` or ``jacobi``), and
each component's communication step [s], in the Gauss–Seidel order, with the
parameter that is that step (:class:`cosim.system.StepParameter`), if any.

``type="com.opensimulationplatform"``: what libcosim's SSP loader reads
(``src/cosim/ssp/ssp_parser.cpp``): ``osp:Algorithm/osp:FixedStepAlgorithm
baseStepSize`` in the ``DefaultExperiment`` and an ``osp:StepSizeHint value``
per component.

:func:`open_system` (``cosim run SYSTEM.ssp``) reads an archive or an unpacked
``SystemStructure.ssd`` back, validated against the SSP 1.0 schemas fmpy ships:
the MK plant and controller (matched by instance name and model identifier),
the connections as the SSD has them, the parameter bindings, the stop time and,
from the ``org.mk-cosim`` annotation, dt, the steps, the exchange and the order;
without it, defaults it reports (:attr:`SspSystem.defaults`).  Every error is a
:class:`cosim.errors.ConfigError` of one line that names the element.
"""

from __future__ import annotations

import contextlib
import hashlib
import math
import os
import posixpath
import re
import secrets
import shutil
import tempfile
import urllib.parse
import zipfile
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, NoReturn

from .errors import ConfigError
from .mk_system import MK
from .osp import limitations as osp_limitations
from .osp import step_size as osp_step_size
from .system import Component, Connection, System
from .targets import Limitation, xs_number

if TYPE_CHECKING:
    from .config import RunConfig
    from .fmu import ExtractedFmu

__all__ = [
    "ANNOTATION_TYPE",
    "DEFAULT_OUT",
    "NAMESPACE",
    "SSD_NAME",
    "SspSystem",
    "base_units",
    "check_members",
    "limitations",
    "open_system",
    "ssd_document",
    "write",
]

#: What ``cosim export ssp`` writes without ``--out``.
DEFAULT_OUT = "MK.ssp"
#: The system structure's name in an archive (SSP 1.0, section 7).
SSD_NAME = "SystemStructure.ssd"
#: Our annotation's type and namespace.
ANNOTATION_TYPE = "org.mk-cosim"
NAMESPACE = "urn:x-mk-cosim:ssp:1"
#: libcosim's annotation type (``ssp_parser.cpp`` compares it literally).
OSP_TYPE = "com.opensimulationplatform"

SSD = "http://ssp-standard.org/SSP1/SystemStructureDescription"
SSC = "http://ssp-standard.org/SSP1/SystemStructureCommon"
SSV = "http://ssp-standard.org/SSP1/SystemStructureParameterValues"
OSP = "http://opensimulationplatform.com/SSP/OSPAnnotations"
#: libcosim reads the SSD with boost's property tree, which knows elements by their literal
#: prefixed names (``ssd:Elements``, ``ssc:Real``, ``osp:Algorithm``): these prefixes, exactly.
_NSMAP = {"ssd": SSD, "ssc": SSC, "ssv": SSV, "osp": OSP, "mk": NAMESPACE}
_FMU_TYPE = "application/x-fmu-sharedlibrary"

# -- units ---------------------------------------------------------------------------------------

#: SI base units of SSP's ``ssc:BaseUnit`` (and FMI 2.0's), in its attribute order.
_BASE = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")
#: Derived units that the unit strings may use, in base units.
_DERIVED = {
    "N": {"kg": 1, "m": 1, "s": -2},
    "Hz": {"s": -1},
    "J": {"kg": 1, "m": 2, "s": -2},
    "W": {"kg": 1, "m": 2, "s": -3},
}
_FACTOR = re.compile(r"([A-Za-z]+)(-?\d+)?|1")


def base_units(unit: str) -> dict[str, int]:
    """The SI base-unit exponents of ``unit`` (``"N.m"``: kg 1, m 2, s -2), the zero ones left out.

    A unit is factors joined by ``.``, with one ``/`` before the factors of the
    denominator; a factor is a symbol and an optional integer exponent (``m2``)
    or ``1``.  :class:`ConfigError` for anything else.
    """
    numerator, slash, denominator = unit.partition("/")
    exponents: dict[str, int] = {}
    for sign, part in ((1, numerator), (-1, denominator if slash else "")):
        for factor in part.split(".") if part else []:
            found = _FACTOR.fullmatch(factor)
            if found is None or (slash and "/" in denominator):
                raise ConfigError(f"unit {unit!r}: cannot read {factor!r}", parameter="unit", value=unit)
            if factor == "1":
                continue
            symbol, power = found.group(1), int(found.group(2) or 1)
            parts = _DERIVED.get(symbol, {symbol: 1} if symbol in _BASE else None)
            if parts is None:
                raise ConfigError(
                    f"unit {unit!r}: {symbol!r} is no SI base unit nor one of {', '.join(_DERIVED)}",
                    parameter="unit",
                    value=unit,
                )
            for base, k in parts.items():
                exponents[base] = exponents.get(base, 0) + sign * power * k
    return {b: exponents[b] for b in _BASE if exponents.get(b)}


# -- writing -------------------------------------------------------------------------------------


def _sources(config: RunConfig, fmus: Mapping[str, Path]) -> dict[str, str]:
    """Component name to its FMU's name in the archive (``resources/<model>.fmu``; one per distinct file)."""
    names: dict[str, str] = {}
    taken: dict[str, Path] = {}
    for component in config.system.components:
        if component.name not in fmus:
            raise ConfigError(
                f"fmus has no FMU for {component.name}; give one for each of: {', '.join(config.system.names)}",
                instance=component.name,
                parameter="fmus",
            )
        path = Path(fmus[component.name]).resolve()
        name = f"resources/{component.model}.fmu"
        if name in taken and taken[name] != path:
            name = f"resources/{component.model}-{component.name}.fmu"
        taken[name] = path
        names[component.name] = name
    return names


def ssd_document(config: RunConfig, sources: Mapping[str, str]) -> bytes:
    """The ``SystemStructure.ssd`` of ``config``, its components' FMUs at ``sources`` (names in the archive)."""
    from lxml import etree

    def ssd(tag: str) -> str:
        return f"{{{SSD}}}{tag}"

    def sub(parent: Any, ns: str, tag: str, **attrib: str) -> Any:
        return etree.SubElement(parent, f"{{{ns}}}{tag}", attrib)

    system = config.system
    root = etree.Element(ssd("SystemStructureDescription"), {"name": system.name, "version": "1.0"}, nsmap=_NSMAP)
    sys_el = sub(root, SSD, "System", name=system.name, description=system.description)
    elements = sub(sys_el, SSD, "Elements")
    units: set[str] = set()
    steps = {name: n * config.dt for name, n in config.step_counts.items()}
    for component in system.components:
        el = sub(elements, SSD, "Component", name=component.name, type=_FMU_TYPE, source=sources[component.name])
        connectors = sub(el, SSD, "Connectors")
        for c in component.connectors():
            connector = sub(connectors, SSD, "Connector", name=c.name, kind=c.kind, description=c.description)
            if c.type == "Real":
                kind = sub(connector, SSC, "Real")
                if c.unit is not None:
                    kind.set("unit", c.unit)
                    units.add(c.unit)
            else:
                sub(connector, SSC, c.type)
        values = config.instance_parameters(component.name)
        if values:
            binding = sub(sub(el, SSD, "ParameterBindings"), SSD, "ParameterBinding")
            pset = sub(sub(binding, SSD, "ParameterValues"), SSV, "ParameterSet", version="1.0", name=component.name)
            parameters = sub(pset, SSV, "Parameters")
            for name, value in values.items():
                var = component.variable(name)
                assert var is not None  # RunConfig checked it
                p = sub(parameters, SSV, "Parameter", name=name)
                typed = sub(p, SSV, var.type, value=xs_number(value))
                if var.type == "Real" and var.unit is not None:
                    typed.set("unit", var.unit)
        annotation = sub(sub(el, SSD, "Annotations"), SSC, "Annotation", type=OSP_TYPE)
        # as in the OSP export: the double libcosim reads as exactly this many base steps of integer ns
        sub(annotation, OSP, "StepSizeHint", value=xs_number(osp_step_size(config, component.name)))
    connections = sub(sys_el, SSD, "Connections")
    for link in system.connections:
        (start, start_var), (end, end_var) = link.source.split(".", 1), link.target.split(".", 1)
        sub(connections, SSD, "Connection", startElement=start, startConnector=start_var, endElement=end,
            endConnector=end_var)  # fmt: skip
    if units:
        units_el = sub(root, SSD, "Units")
        for unit in sorted(units):
            exponents = {k: str(v) for k, v in base_units(unit).items()}
            sub(sub(units_el, SSC, "Unit", name=unit), SSC, "BaseUnit", **exponents)
    experiment = sub(root, SSD, "DefaultExperiment", startTime="0", stopTime=xs_number(config.resolved_stop_time))
    annotations = sub(experiment, SSD, "Annotations")
    ours = sub(sub(annotations, SSC, "Annotation", type=ANNOTATION_TYPE), NAMESPACE, "CoSimulation", version="1",
               baseStep=xs_number(config.dt), exchange=config.exchange)  # fmt: skip
    for name in system.order:
        step = sub(ours, NAMESPACE, "Component", name=name, step=xs_number(steps[name]))
        parameter = system.step_parameter(name)
        if parameter is not None:
            step.set("stepParameter", parameter)
    osp = sub(sub(sub(annotations, SSC, "Annotation", type=OSP_TYPE), OSP, "Algorithm"), OSP, "FixedStepAlgorithm")
    osp.set("baseStepSize", xs_number(config.dt))
    return bytes(etree.tostring(root, xml_declaration=True, encoding="UTF-8", pretty_print=True))


def write(
    config: RunConfig,
    fmus: Mapping[str, Path],
    out: Path,
    *,
    replace: bool,
    should_stop: Callable[[], bool] | None = None,
) -> Path:
    """Write the SSP archive of ``config`` to ``out`` (a temporary sibling, then renamed); return ``out``.

    Parameters
    ----------
    config : RunConfig
        The run: its system, steps, parameters, stop time and exchange.
    fmus : mapping
        Component name to its built ``.fmu`` (:func:`cosim.build.ensure_fmus`).
    out : Path
        The archive to write.
    replace : bool
        Replace an existing ``out``; without it an existing ``out`` is a :class:`ConfigError`.
        Only an SSP archive (a zip with a ``SystemStructure.ssd``) or an empty file is
        replaced, never another file; a symbolic link is written through (the link stays).
    should_stop : callable, optional
        Asked just before the result is renamed into place: True stops the write
        (:class:`cosim.master.Interrupted`), and nothing is left of it.
    """
    out = given = Path(out)
    shown = str(given)

    def refuse(reason: str) -> NoReturn:
        raise ConfigError(f"{shown!r} {reason}", parameter="out", value=shown, reason=reason)

    if not replace and (out.exists() or out.is_symlink()):
        refuse("exists; give --force to replace it")
    if out.is_symlink():
        if not out.exists():
            refuse("is a symbolic link to nothing: not replaced, even with --force; give a file name")
        out = Path(os.path.realpath(out))  # write through the link, as into a file
    if out.is_dir():
        refuse("is a folder")
    if out.exists() and not _replaceable(out):
        refuse(f"is not an SSP archive (a zip with a {SSD_NAME}) nor empty: not replaced, even with --force")
    sources = _sources(config, fmus)
    document = ssd_document(config, sources)
    _validate(_parse(document, SSD_NAME), SSD_NAME)  # what we write, we read
    parent = out.parent
    if not parent.is_dir():
        raise ConfigError(
            f"{str(out)!r}: the folder {str(parent)!r} does not exist",
            parameter="out",
            value=str(out),
            reason=f"is in a folder that does not exist ({str(parent)!r})",
        )
    temporary = str(parent / f".{out.name[:64]}.{secrets.token_hex(6)}.tmp")  # short: NAME_MAX
    try:  # the mode the umask gives, as any new file (no process-wide umask dance)
        fd = os.open(temporary, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    except OSError as err:
        raise type(err)(err.errno, err.strerror, shown) from None
    try:
        with os.fdopen(fd, "wb") as f, zipfile.ZipFile(f, "w", zipfile.ZIP_DEFLATED) as zf:
            zf.writestr(SSD_NAME, document)
            written = set()
            for component in config.system.components:
                name = sources[component.name]
                if name not in written:  # an FMU is a zip archive already: stored as it is
                    zf.write(fmus[component.name], name, compress_type=zipfile.ZIP_STORED)
                    written.add(name)
        if should_stop is not None and should_stop():
            from .master import Interrupted

            raise Interrupted("before the archive was renamed into place")
        if replace:
            os.replace(temporary, out)
        else:  # a file that appeared at out since the check above is kept: link fails where it exists
            try:
                os.link(temporary, out)
            except FileExistsError:
                refuse("exists; give --force to replace it")
            os.unlink(temporary)
    except BaseException as err:
        with contextlib.suppress(OSError):
            os.unlink(temporary)
        if isinstance(err, OSError):  # a full disk: name the file being written, not the hidden temporary
            raise type(err)(err.errno, err.strerror, shown) from None
        raise
    return given


def _replaceable(path: Path) -> bool:
    """Whether ``--force`` may replace the file ``path``: an SSP archive (ours or another's) or an empty file."""
    if not path.is_file():
        return False
    if path.stat().st_size == 0:
        return True
    try:
        with zipfile.ZipFile(path) as zf:
            return SSD_NAME in zf.namelist()
    except (zipfile.BadZipFile, OSError, EOFError, ValueError):
        return False


def limitations(config: RunConfig) -> list[Limitation]:
    """What other SSP runners do differently with this configuration (warnings: ``cosim run FILE.ssp`` replays it).

    libcosim's SSP loader runs its fixed-step algorithm: Jacobi (all step, then
    transfer), each component at its ``osp:StepSizeHint``, and never reads the
    controller's ``t_next``.  FMPy's ``simulate_ssp`` is Jacobi too, steps every
    component at one step size, and applies neither the SSD's parameter bindings
    nor its DefaultExperiment (it takes ``parameter_set``, ``stop_time`` and
    ``step_size`` as arguments; without them it runs 1 s in 100 steps).
    """
    # libcosim's SSP loader runs what its OSP configuration would: the same differences, as warnings here
    limits = [Limitation(f"libcosim's SSP loader: {limit.text}") for limit in osp_limitations(config)]
    if config.exchange == "gauss-seidel":
        limits.append(
            Limitation(
                "FMPy's SSP runner exchanges Jacobi, not Gauss-Seidel controller first: the torque acts one "
                "controller step late, as with cosim run --exchange jacobi"
            )
        )
    controller = config.values().get("controller", {})
    timed = [name for name in ("delay", "jitter") if controller.get(name, 0.0) != 0.0]
    if timed:
        limits.append(
            Limitation(
                f"controller.{' and '.join(timed)}: FMPy's SSP runner steps at one fixed step and ignores the "
                "controller's t_next: it samples and releases its torque only at its step ends"
            )
        )
    steps = {name: n * config.dt for name, n in config.step_counts.items()}
    if len(set(steps.values())) > 1:
        shown = ", ".join(f"{name} {step:g} s" for name, step in steps.items())
        limits.append(
            Limitation(f"FMPy's SSP runner steps every component at one step size, not each at its own ({shown})")
        )
    values = ", ".join(config.system.names)
    limits.append(
        Limitation(
            f"FMPy's SSP runner ignores the SSD's parameter bindings ({values}) and DefaultExperiment: give it "
            f"parameter_set=, stop_time={config.resolved_stop_time:g} and step_size={config.dt:g}"
        )
    )
    return limits


# -- reading -------------------------------------------------------------------------------------


@dataclass
class SspSystem:
    """An SSP opened for a run: the settings it says, its system, and its FMUs (extracted while open).

    ``settings`` holds the :class:`cosim.config.RunConfig` fields (``dt``, ``stop_time``,
    ``steps``, ``parameters``, ``exchange``); a step equal to ``dt`` is left out, so that a
    new ``dt`` moves it along, as it does in ``cosim run``.  ``defaults`` says, by setting
    (``dt``, ``steps``, ``exchange``), which are defaults because the SSD has no
    ``org.mk-cosim`` annotation, and where they come from.
    """

    path: Path
    system: System
    settings: dict[str, Any]
    fmus: dict[str, ExtractedFmu]
    defaults: dict[str, str] = field(default_factory=dict)
    sha256: str = ""
    where: str = ""  # the SSD as errors name it
    #: The SSD element each setting came from: ``"dt"``, ``"stop_time"``, ``"step controller"``.
    origins: dict[str, str] = field(default_factory=dict)

    @property
    def config(self) -> RunConfig:
        """The run as the SSP says it."""
        from .config import RunConfig

        return RunConfig(**self.settings, system=self.system)

    def binding(self, instance: str, parameter: str, value: object) -> str | None:
        """The SSD element that bound ``instance.parameter`` to ``value``, for an error message; None if none did."""
        bound = self.settings["parameters"].get(instance, {})
        given = bound.get(parameter)
        nan = isinstance(given, float) and isinstance(value, float) and math.isnan(given) and math.isnan(value)
        if parameter in bound and (given == value or nan):
            return f"{self.where}: ssv:Parameter {instance}.{parameter}"
        return None

    def origin(self, err: ConfigError) -> str | None:
        """The SSD element that gave the setting ``err`` refuses (``dt``, a step, the stop time), or None."""
        key = {"dt": "dt", "stop_time": "stop_time", "step": f"step {err.instance}"}.get(err.parameter or "")
        return None if key is None else self.origins.get(key)

    def describe(self) -> dict[str, str]:
        """What ``metrics.json`` records of it: the path and the SHA-256 of the file that was read."""
        return {"ssp": str(self.path), "sha256": self.sha256}


def check_members(zf: zipfile.ZipFile, what: str) -> None:
    """Refuse an archive with an entry that would extract outside its folder (see :func:`cosim.fmu.check_archive`).

    And one with an encrypted entry, which cannot be read without a password.
    """
    from .fmu import unsafe_member

    for info in zf.infolist():
        problem = unsafe_member(info)
        if problem is None and info.flag_bits & 0x1:  # zipfile would raise RuntimeError when it reads it
            problem = "is encrypted (an SSP's entries are not)"
        if problem is not None:
            raise ConfigError(f"{what}: entry {info.filename!r} {problem}; nothing extracted")


#: The largest SSD or SSV read [bytes]: it is read into memory (an SSD of two FMUs is about 20 KB).
MAX_DOCUMENT = 64 << 20


def _referenced(root: Any, members: list[str]) -> list[tuple[str, bool]]:
    """The archive entries the SSD names as a source (FMUs, parameter sets): all that is extracted.

    Each with whether it is a document (a parameter set, read whole: its size is checked before it
    is extracted).  An entry that nothing names (a zip bomb's gigabytes) is never written out.
    """
    by_name = {posixpath.normpath(m): m for m in members if not m.endswith("/")}
    wanted: list[tuple[str, bool]] = []
    for tag in ("Component", "ParameterBinding"):
        for el in root.iter(_q(SSD, tag)):
            source = el.get("source")
            if not source:
                continue
            for path in (source, urllib.parse.urlsplit(source).path):  # as _source and _bindings read it
                member = by_name.get(posixpath.normpath(urllib.parse.unquote(path)))
                if member is not None and (member, tag == "ParameterBinding") not in wanted:
                    wanted.append((member, tag == "ParameterBinding"))
    return wanted


def _check_size(size: int, what: str) -> None:
    """Refuse a document of ``size`` bytes over :data:`MAX_DOCUMENT` before it is read (a zip bomb's claim)."""
    if size > MAX_DOCUMENT:
        raise ConfigError(f"{what} is {size:,} bytes; an SSP document over {MAX_DOCUMENT:,} bytes is refused")


def _parse(data: bytes, what: str) -> Any:
    from lxml import etree

    parser = etree.XMLParser(resolve_entities=False, no_network=True, huge_tree=False)
    try:
        tree = etree.fromstring(data, parser).getroottree()
    except etree.XMLSyntaxError as err:
        line = err.lineno if err.lineno else "?"
        message = err.msg.splitlines()[0] if err.msg else "not well-formed"
        raise ConfigError(f"{what}: malformed XML at line {line}: {message}") from None
    if tree.docinfo.doctype or tree.docinfo.internalDTD is not None:
        # entities are never resolved (no file is read, no network), but one left in the tree breaks the
        # schema validator; SSP documents have no DTD
        raise ConfigError(f"{what}: has a DOCTYPE (entity declarations); an SSP document has none")
    return tree


def _short(text: str) -> str:
    """lxml's message with namespaces as their prefixes (``{http://...SystemStructureDescription}x``: ``ssd:x``)."""
    for prefix, uri in _NSMAP.items():
        text = text.replace(f"{{{uri}}}", f"{prefix}:")
    return " ".join(text.split())


_SCHEMAS: dict[str, Any] = {}


def _schema(name: str) -> Any:
    from lxml import etree

    if name not in _SCHEMAS:
        import fmpy.ssp.ssd

        _SCHEMAS[name] = etree.XMLSchema(file=str(Path(fmpy.ssp.ssd.__file__).parent / "schema" / name))
    return _SCHEMAS[name]


def _validate(tree: Any, what: str, schema: str = "SystemStructureDescription.xsd") -> None:
    """Validate against fmpy's SSP 1.0 schema, as ``fmpy.ssp.ssd.validate_tree`` does; the first error only."""
    from lxml import etree

    checker = _schema(schema)
    try:
        valid = checker.validate(tree)
    except etree.Error as err:  # lxml's "Internal error in XML Schema validation"
        raise ConfigError(f"{what}: cannot be checked against the SSP 1.0 schema ({err})") from None
    if not valid:
        entry = checker.error_log[0]
        raise ConfigError(f"{what} line {entry.line}: fails the SSP 1.0 schema: {_short(entry.message)}")


def _q(ns: str, tag: str) -> str:
    return f"{{{ns}}}{tag}"


def _float(text: str | None, where: str) -> float | None:
    """An xs:double attribute as a float (None if absent); ASCII, no ``_``: Python's float reads '0_01' as 1.0."""
    if text is None:
        return None
    try:
        if not text.isascii() or "_" in text:
            raise ValueError
        return float(text)
    except ValueError:
        raise ConfigError(f"{where} = {text!r} is not a number") from None


def _step(text: str | None, where: str) -> float | None:
    """A step attribute [s]: a finite number > 0 (None if absent), refused here so that the error names it."""
    value = _float(text, where)
    if value is not None and not (math.isfinite(value) and value > 0.0):
        raise ConfigError(f"{where} = {value!r} is not allowed: it must be a finite number > 0")
    return value


def _digest(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


@contextlib.contextmanager
def open_system(path: Path) -> Iterator[SspSystem]:
    """Open an SSP archive (``.ssp``), an unpacked ``SystemStructure.ssd`` or the folder that holds one.

    Everything is checked before the FMUs are extracted: the archive's entries
    (none may extract outside its folder; only those the SSD names are extracted),
    the SSD (well-formed, no DOCTYPE, at most :data:`MAX_DOCUMENT` bytes, the SSP 1.0
    schema), the components (the MK plant and controller), their FMUs (present,
    of the model identifier), the connections, the parameter bindings, the
    annotations.  The files extracted are removed when the context ends.

    Raises
    ------
    ConfigError
        One line naming the element that is wrong.
    """
    path = Path(path)
    shown = str(path)
    if not path.exists():
        raise ConfigError(f"SYSTEM {shown!r} does not exist; give an .ssp archive or a SystemStructure.ssd")
    if not (path.is_dir() or path.is_file()):  # a FIFO would block the read for ever (a stop signal only sets a flag)
        raise ConfigError(f"SYSTEM {shown!r} is not a regular file; give an .ssp archive or a SystemStructure.ssd")
    with contextlib.ExitStack() as stack:
        if zipfile.is_zipfile(path) and path.is_file():
            where, archive, digest_of = f"{shown}: {SSD_NAME}", True, path
            folder = Path(tempfile.mkdtemp(prefix="mk-ssp-"))
            stack.callback(shutil.rmtree, folder, True)
            try:
                with zipfile.ZipFile(path) as zf:
                    check_members(zf, shown)
                    if SSD_NAME not in zf.namelist():
                        raise ConfigError(f"{shown}: the archive has no {SSD_NAME}; it is not an SSP")
                    _check_size(zf.getinfo(SSD_NAME).file_size, f"{shown}: {SSD_NAME}")
                    tree = _parse(zf.read(SSD_NAME), where)
                    _validate(tree, where)  # before anything is extracted
                    for member, document in _referenced(tree.getroot(), zf.namelist()):
                        if document:
                            _check_size(zf.getinfo(member).file_size, f"{shown}: {member}")
                        zf.extract(member, folder)
            except ConfigError:
                raise
            except (zipfile.BadZipFile, OSError, EOFError, ValueError, NotImplementedError) as err:
                raise ConfigError(f"{shown}: the archive cannot be read ({err})") from None
            base = folder
        else:
            if path.is_dir():
                ssd_path, where = path / SSD_NAME, f"{shown}/{SSD_NAME}"
                if not ssd_path.is_file():
                    raise ConfigError(f"SYSTEM {shown!r} is a folder without a {SSD_NAME}")
            elif path.suffix.lower() == ".ssp":
                raise ConfigError(f"{shown}: not a zip archive; an .ssp is a zip with a {SSD_NAME}")
            else:
                ssd_path, where = path, shown
            archive, digest_of, base = False, ssd_path, ssd_path.parent
            try:
                _check_size(ssd_path.stat().st_size, where)
                data = ssd_path.read_bytes()
            except OSError as err:
                raise ConfigError(f"{where}: cannot be read ({err.strerror or err})") from None
            tree = _parse(data, where)
            _validate(tree, where)
        loaded = _read(tree.getroot(), base, where, archive=archive, shown=shown, stack=stack)
        loaded.sha256 = _digest(digest_of)
        yield loaded


def _components(root: Any, where: str) -> dict[str, Any]:
    elements = root.find(f"{_q(SSD, 'System')}/{_q(SSD, 'Elements')}")
    found: dict[str, Any] = {}
    kinds = []
    for el in [] if elements is None else list(elements):
        if not isinstance(el.tag, str):
            continue  # a comment
        if el.tag != _q(SSD, "Component"):
            kinds.append(_short(el.tag))
            continue
        if el.get("name") in found:
            raise ConfigError(f"{where}: ssd:Component {el.get('name')!r} is declared twice")
        found[el.get("name")] = el
    wanted = {c.name: c.model for c in MK.components}
    if kinds or sorted(found) != sorted(wanted):
        have = ", ".join(sorted(found)) or "none"
        raise ConfigError(
            f"{where}: cosim run runs the MK system, components "
            + " and ".join(f"{n} ({m})" for n, m in wanted.items())
            + f"; this system has components {have}"
            + (f" and {', '.join(kinds)}" if kinds else "")
        )
    return found


def _resolved(source: str, base: Path, what: str) -> Path:
    """A binding's ``source`` (a relative path): a file inside ``base``, the SSP's folder, never outside it."""
    parsed = urllib.parse.urlsplit(source)
    if parsed.scheme or parsed.netloc:
        raise ConfigError(f"{what}: source {source!r} is no relative path")
    target = base / urllib.parse.unquote(parsed.path)
    if not os.path.realpath(target).startswith(os.path.realpath(base) + os.sep):
        raise ConfigError(f"{what}: source {source!r} is outside the SSP's folder")
    if not target.is_file():  # a folder, a FIFO (which would block the read)
        raise ConfigError(f"{what}: source {source!r} " + ("is not a file" if target.exists() else "does not exist"))
    return target


def _source(el: Any, base: Path, where: str, archive: bool) -> Path:
    name, source = el.get("name"), el.get("source")
    what = f"{where}: ssd:Component {name!r}"
    kind = el.get("type", _FMU_TYPE)
    if kind != _FMU_TYPE:
        raise ConfigError(f"{what}: type {kind!r} is not an FMU ({_FMU_TYPE})")
    parsed = urllib.parse.urlsplit(source)
    if parsed.scheme not in ("", "file") or parsed.netloc:
        raise ConfigError(f"{what}: source {source!r} is no relative path or file: URI")
    relative = urllib.parse.unquote(parsed.path)
    if parsed.scheme == "file" and not relative.startswith("/"):  # it would be read from the current folder
        raise ConfigError(f"{what}: source {source!r} is a relative file: URI; give file:///PATH or a relative path")
    target = Path(relative) if parsed.scheme == "file" else base / relative
    if archive and not (_inside(target, base) and target.exists()):
        raise ConfigError(f"{what}: source {source!r} is not in the archive")
    if not target.exists():
        raise ConfigError(f"{what}: source {source!r} does not exist ({target})")
    if not target.is_file():  # a folder, a FIFO (which would block the read)
        raise ConfigError(f"{what}: source {source!r} is not a file ({target})")
    return target


def _inside(target: Path, base: Path) -> bool:
    """Whether ``target`` is in the folder ``base`` (symbolic links and ``..`` followed)."""
    return os.path.realpath(target).startswith(os.path.realpath(base) + os.sep)


def _connector_check(el: Any, component: Component, where: str) -> None:
    """A declared connector must be a variable of the component, of its kind, type and unit."""
    for c in el.iter(_q(SSD, "Connector")):
        name, kind = c.get("name"), c.get("kind")
        what = f"{where}: ssd:Connector {component.name}.{name}"
        var = component.variable(name)
        if var is None:
            raise ConfigError(f"{what}: {component.model} has no variable {name!r}")
        if kind != var.causality:
            raise ConfigError(f"{what}: kind {kind!r} differs from the FMU's {var.causality!r}")
        typed = next((t for t in c if isinstance(t.tag, str) and t.tag.startswith(f"{{{SSC}}}")), None)
        if typed is None:
            continue
        declared = typed.tag.split("}")[1]
        if declared != var.type:
            raise ConfigError(f"{what}: type {declared} differs from the FMU's {var.type}")
        unit = typed.get("unit")
        if unit is not None and unit != var.unit:
            raise ConfigError(f"{what}: unit {unit!r} differs from the FMU's {var.unit!r}")


def _bindings(el: Any, component: Component, base: Path, where: str) -> dict[str, float | int]:
    """The values of a component's parameter bindings (inline or an ``.ssv`` file), later bindings winning."""
    from .config import check_value

    values: dict[str, float | int] = {}
    for binding in el.iter(_q(SSD, "ParameterBinding")):
        what = f"{where}: ssd:ParameterBinding of {component.name}"
        if binding.get("prefix"):
            raise ConfigError(f"{what}: prefix {binding.get('prefix')!r} is not supported; bind bare names")
        kind = binding.get("type", "application/x-ssp-parameter-set")
        if kind != "application/x-ssp-parameter-set":
            raise ConfigError(f"{what}: type {kind!r} is not supported; cosim run reads ssv parameter sets")
        if binding.find(_q(SSD, "ParameterMapping")) is not None:
            raise ConfigError(f"{what}: ssd:ParameterMapping is not supported; bind the parameters' own names")
        source = binding.get("source")
        if source is not None:
            ssv = _resolved(source, base, what)
            ssv_where = f"{where}: {source}"
            _check_size(ssv.stat().st_size, ssv_where)
            ssv_tree = _parse(ssv.read_bytes(), ssv_where)
            _validate(ssv_tree, ssv_where, "SystemStructureParameterValues.xsd")
            sets = [ssv_tree.getroot()]
        else:
            sets = list(binding.iter(_q(SSV, "ParameterSet")))
            for pset in sets:  # the SSD's schema leaves inline content unchecked (xs:any, lax)
                _validate(_detached(pset), what, "SystemStructureParameterValues.xsd")
        for pset in sets:
            seen: set[str] = set()
            for p in pset.iter(_q(SSV, "Parameter")):
                name = p.get("name")
                here = f"{where}: ssv:Parameter {component.name}.{name}"
                if name in seen:
                    raise ConfigError(f"{here} is given twice in one ssv:ParameterSet; give it once")
                seen.add(name)
                var = component.variable(name)
                if var is None or var.causality != "parameter":
                    valid = ", ".join(component.names("parameter"))
                    raise ConfigError(
                        f"{here}: {name!r} is no parameter of {component.model}; valid: {valid}",
                        instance=component.name,
                        parameter=name,
                    )
                typed = next((t for t in p if isinstance(t.tag, str) and t.tag.startswith(f"{{{SSV}}}")), None)
                if typed is None or typed.tag not in (_q(SSV, "Real"), _q(SSV, "Integer")):
                    kind = "none" if typed is None else _short(typed.tag)
                    raise ConfigError(f"{here}: a value of type {kind}; cosim run sets ssv:Real and ssv:Integer")
                unit = typed.get("unit")  # SSP: the value is in this unit; cosim run converts none
                if unit is not None and unit != var.unit:
                    raise ConfigError(
                        f"{here}: unit {unit!r} differs from the FMU's {var.unit!r}; give the value in {var.unit!r}",
                        instance=component.name,
                        parameter=name,
                    )
                text = typed.get("value")
                number: float | int = int(text) if typed.tag == _q(SSV, "Integer") else float(text)
                try:
                    values[name] = check_value(component.name, name, var.type, number)
                except ConfigError as err:
                    raise ConfigError(f"{here}: {err}", instance=component.name, parameter=name) from None
    return values


def _detached(element: Any) -> Any:
    """A copy of ``element`` as a document of its own (to validate an inline ParameterSet)."""
    import copy

    from lxml import etree

    return etree.ElementTree(copy.deepcopy(element))


def _read(root: Any, base: Path, where: str, *, archive: bool, shown: str, stack: contextlib.ExitStack) -> SspSystem:
    from .config import EXCHANGES
    from .fmu import ExtractedFmu

    elements = _components(root, where)
    defaults: dict[str, str] = {}
    components = {c.name: c for c in MK.components}
    sources = {name: _source(el, base, where, archive) for name, el in elements.items()}
    for name, el in elements.items():
        _connector_check(el, components[name], where)
    parameters = {name: _bindings(el, components[name], base, where) for name, el in elements.items()}

    system_el = root.find(_q(SSD, "System"))
    if system_el.find(_q(SSD, "ParameterBindings")) is not None:
        raise ConfigError(
            f"{where}: ssd:System has ssd:ParameterBindings; cosim run reads each ssd:Component's own bindings"
        )

    # connections
    connections = []
    for c in system_el.iter(_q(SSD, "Connection")):
        start, end = c.get("startElement"), c.get("endElement")
        text = f"{start}.{c.get('startConnector')} -> {end}.{c.get('endConnector')}"
        if start is None or end is None:
            raise ConfigError(f"{where}: ssd:Connection {text}: a connection to the system's own connectors")
        if any(t.tag == _q(SSC, "LinearTransformation") or "Mapping" in str(t.tag) for t in c):
            raise ConfigError(f"{where}: ssd:Connection {text}: cosim run makes no transformations")
        connections.append(Connection(f"{start}.{c.get('startConnector')}", f"{end}.{c.get('endConnector')}"))

    # annotations: ours, else libcosim's base step, else the defaults
    experiment = root.find(_q(SSD, "DefaultExperiment"))
    ours = osp_step = None
    if experiment is not None:
        for a in experiment.iter(_q(SSC, "Annotation")):
            if a.get("type") == ANNOTATION_TYPE:
                ours = a.find(_q(NAMESPACE, "CoSimulation"))
                if ours is None:
                    raise ConfigError(f"{where}: the {ANNOTATION_TYPE} annotation has no mk:CoSimulation")
            elif a.get("type") == OSP_TYPE:
                fixed = a.find(f"{_q(OSP, 'Algorithm')}/{_q(OSP, 'FixedStepAlgorithm')}")
                if fixed is not None:
                    osp_step = _step(fixed.get("baseStepSize"), f"{where}: osp:FixedStepAlgorithm baseStepSize")
    steps: dict[str, float] = {}
    origins: dict[str, str] = {}
    order = MK.order
    if ours is not None:
        origins["dt"] = "mk:CoSimulation baseStep"
        what = f"{where}: mk:CoSimulation"
        dt = _step(ours.get("baseStep"), f"{what} baseStep")
        if dt is None:
            raise ConfigError(f"{what}: no baseStep")
        exchange = ours.get("exchange", "gauss-seidel")
        if exchange not in EXCHANGES:
            raise ConfigError(f"{what} exchange = {exchange!r} is not allowed; choose one of: {', '.join(EXCHANGES)}")
        listed = [c for c in ours if isinstance(c.tag, str) and c.tag == _q(NAMESPACE, "Component")]
        for c in listed:
            name = c.get("name")
            if name not in components:
                valid = ", ".join(MK.names)
                raise ConfigError(f"{what}: mk:Component {name!r} is no component; choose one of: {valid}")
            step = _step(c.get("step"), f"{what}: mk:Component {name!r} step")
            if step is not None:
                steps[name] = step
                origins[f"step {name}"] = f"mk:Component {name!r} step"
        order = tuple(c.get("name") for c in listed) or MK.order
        if sorted(order) != sorted(MK.names):
            raise ConfigError(f"{what}: the mk:Component elements {list(order)} must name each component once")
    else:
        dt = osp_step if osp_step is not None else 0.01
        if osp_step is not None:
            origins["dt"] = "osp:FixedStepAlgorithm baseStepSize"
        exchange = "gauss-seidel"
        defaults["dt"] = f"dt = {dt:g} s" + (" (osp:FixedStepAlgorithm)" if osp_step is not None else " (default)")
        defaults["exchange"] = "exchange = gauss-seidel, controller first (default)"

    # a step parameter bound in the SSD: the component's step (and it must agree with the annotation's)
    for rule in MK.step_parameters:
        bound = parameters[rule.component].pop(rule.parameter, None)
        if bound is None:
            continue
        if not (math.isfinite(bound) and bound > 0.0):  # it is the component's step
            raise ConfigError(
                f"{where}: ssv:Parameter {rule.component}.{rule.parameter} = {bound!r} s is not allowed: it is the "
                f"{rule.component}'s step, and it must be a finite number > 0"
            )
        given = steps.get(rule.component)
        if given is None:
            steps[rule.component] = float(bound)
            origins[f"step {rule.component}"] = f"ssv:Parameter {rule.component}.{rule.parameter}"
            if ours is None:
                defaults["steps"] = f"{rule.component} step = {float(bound):g} s from its bound {rule.parameter}"
        elif bound != given:
            raise ConfigError(
                f"{where}: ssv:Parameter {rule.component}.{rule.parameter} = {bound!r} s differs from the "
                f"{rule.component} step {given!r} s of the mk:CoSimulation annotation; change both, or one and "
                "remove the other"
            )
    if ours is None and not any(r.component in steps for r in MK.step_parameters):
        defaults["steps"] = "every component steps at dt"

    stop_time = None
    if experiment is not None:
        start = _float(experiment.get("startTime"), f"{where}: ssd:DefaultExperiment startTime")
        if start not in (None, 0.0):
            raise ConfigError(f"{where}: ssd:DefaultExperiment startTime = {start!r}; cosim run starts at 0")
        stop_time = _step(experiment.get("stopTime"), f"{where}: ssd:DefaultExperiment stopTime")
        if stop_time is not None:
            origins["stop_time"] = "ssd:DefaultExperiment stopTime"

    try:
        if set(connections) == set(MK.connections) and len(connections) == len(MK.connections) and order == MK.order:
            system = MK  # the system as built in: the run is the same run as cosim run's
        else:
            system = System(
                name=MK.name,
                description=MK.description,
                components=MK.components,
                connections=tuple(connections),
                order=tuple(order),
                step_parameters=MK.step_parameters,
                rules=MK.rules,
            )
    except ConfigError as err:
        reason = err.reason or str(err)
        if reason.startswith("connection "):  # "connection a.x -> b.y: ..."
            raise ConfigError(f"{where}: ssd:Connection {reason.removeprefix('connection ')}") from None
        if reason.endswith(" is fed twice"):
            raise ConfigError(f"{where}: ssd:Connections: {reason}") from None
        raise ConfigError(f"{where}: ssd:Connection {reason}") from None

    fmus: dict[str, ExtractedFmu] = {}
    by_file: dict[Path, ExtractedFmu] = {}
    for name, target in sources.items():
        key = target.resolve()
        what = f"{where}: ssd:Component {name!r} source {elements[name].get('source')!r}"
        if key not in by_file:
            try:
                extracted = ExtractedFmu(target, shown_path=f"{shown}:{elements[name].get('source')}")
            except ConfigError as err:
                raise ConfigError(f"{what}: {err}") from None
            except Exception as err:  # not an FMU: fmpy raises what it meets (BadZipFile, KeyError, XML errors)
                raise ConfigError(f"{what}: not a readable FMU ({type(err).__name__}: {err})") from None
            stack.callback(extracted.close)
            by_file[key] = extracted
        fmu = fmus[name] = by_file[key]
        component = components[name]
        if fmu.model_identifier != component.model:
            raise ConfigError(f"{what}: its model identifier is {fmu.model_identifier}, not {component.model}")
    for c in system.connections:
        for end, causality in ((c.source, "output"), (c.target, "input")):
            instance, _, variable = end.partition(".")
            var = fmus[instance].variables.get(variable)
            if var is None or var.causality != causality:
                raise ConfigError(
                    f"{where}: ssd:Connection {c.source} -> {c.target}: {fmus[instance].path.name} has no "
                    f"{causality} {variable}"
                )
    settings = {
        "dt": dt,
        "stop_time": stop_time,
        "steps": {name: step for name, step in steps.items() if step != dt},
        "parameters": {name: values for name, values in parameters.items() if values},
        "exchange": exchange,
    }
    return SspSystem(Path(shown), system, settings, fmus, defaults, where=where, origins=origins)
