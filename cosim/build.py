"""Build the two MK FMUs from ``fmu_src`` with pythonfmu, each with model code of its own.

pythonfmu imports an FMU's code by module name into the host's one
interpreter, so two FMUs that ship a module of the same name share whichever
was imported first (PythonFMU issue #228).  Every build therefore bundles the
sources as a package named after the FMU *and* a digest of the sources, with a
one-line entry script of the same name::

    resources/mkrobotplant_<digest>.py        from mkrobotplant_<digest>_pkg.mk_plant import MKRobotPlant
    resources/mkrobotplant_<digest>_pkg/...   a copy of fmu_src

Two builds whose code differs never share a module, and the plant never runs
the controller's copy.  The digest also tells whether a built FMU is stale.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path

__all__ = [
    "FMUS",
    "FmuSpec",
    "build_fmus",
    "built_module",
    "default_fmu_dir",
    "ensure_fmus",
    "main",
    "source_digest",
    "source_dir",
]

#: Changes whenever this module changes what it writes into an FMU.
_LAYOUT_VERSION = "4"

# The entry module pythonfmu imports.  pythonfmu 0.7.0's findClass (PySlaveInstance.cpp)
# re-executes this file at every fmi2Instantiate (globals: the module's, locals: a new
# dict), keeps a reference to every class it finds there (a list it never frees), and
# calls Py_DECREF on the borrowed PyModule_GetDict result.  Measured: an entry module
# with only an import line lost one reference to its globals per instantiation and failed
# at the second one ("module has no attribute"), a segfault following; one that defined
# its class leaked a class object (~13 KB) per instantiation.  So the class is defined on
# the first import only (a re-execution just names it: what findClass still leaks is then
# one MRO list and its repr strings, about 1 KB), and each instantiation hands one
# reference to the globals back (_KEEP, 8 bytes each), so their count can only grow.
_ENTRY = '''"""Entry module of {spec.class_name} (written by cosim/build.py)."""

if "_CLASS" not in globals():  # the first import; see cosim/build.py for why
    from {package}.{spec.module} import {spec.class_name} as _Model

    _KEEP = [globals()] * 4

    class {spec.class_name}(_Model):
        def __init__(self, **kwargs):
            _KEEP.append(globals())
            super().__init__(**kwargs)

    _CLASS = {spec.class_name}
else:  # pythonfmu re-executing this file: name the existing class, define no new one
    {spec.class_name} = _CLASS
'''


@dataclass(frozen=True)
class FmuSpec:
    """One FMU: its model identifier (the class name) and the module defining the class."""

    class_name: str
    module: str

    @property
    def filename(self) -> str:
        return f"{self.class_name}.fmu"

    def stem(self, digest: str) -> str:
        """Name of the entry module inside the FMU (``resources/slavemodule.txt``)."""
        return f"{self.class_name.lower()}_{digest}"


FMUS = {
    "plant": FmuSpec("MKRobotPlant", "mk_plant"),
    "controller": FmuSpec("MKRobotController", "mk_controller"),
}


def source_dir() -> Path:
    """The ``fmu_src`` package this installation was made from."""
    import fmu_src

    return Path(fmu_src.__file__).resolve().parent


def default_fmu_dir() -> Path:
    """``build/fmu`` of the source checkout, or ``~/.cache/mk-cosim/fmu`` when installed elsewhere."""
    root = source_dir().parent
    if (root / "pyproject.toml").is_file() and os.access(root, os.W_OK):
        return root / "build" / "fmu"
    return Path.home() / ".cache" / "mk-cosim" / "fmu"


def _sources(src: Path) -> list[Path]:
    return sorted(p for p in src.glob("*.py") if p.is_file())


def source_digest(src: Path | None = None) -> str:
    """A 16-hex-digit digest of the FMU sources, the entry module, the pythonfmu version and the layout."""
    import pythonfmu

    src = source_dir() if src is None else Path(src)
    h = hashlib.sha256(f"layout {_LAYOUT_VERSION}; pythonfmu {pythonfmu.__version__}\n{_ENTRY}".encode())
    for path in _sources(src):
        h.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()[:16]


def built_module(fmu: Path) -> str | None:
    """The entry module recorded in an FMU (``resources/slavemodule.txt``), or None if unreadable."""
    try:
        with zipfile.ZipFile(fmu) as zf:
            return zf.read("resources/slavemodule.txt").decode().strip()
    except (OSError, KeyError, zipfile.BadZipFile):
        return None


def _stale(out_dir: Path, digest: str) -> list[str]:
    return [key for key, spec in FMUS.items() if built_module(out_dir / spec.filename) != spec.stem(digest)]


def build_fmus(out_dir: Path, src: Path | None = None, *, force: bool = False) -> dict[str, Path]:
    """Build the FMUs of ``FMUS`` into ``out_dir``, skipping those already built from these sources.

    Parameters
    ----------
    out_dir : Path
        Folder for ``MKRobotPlant.fmu`` and ``MKRobotController.fmu``.
    src : Path, optional
        A copy of ``fmu_src`` to build from (default: this installation's).
    force : bool
        Rebuild even if the FMU is up to date.

    Returns
    -------
    dict
        Instance name (``plant``, ``controller``) to FMU path.
    """
    from pythonfmu import FmuBuilder

    src = source_dir() if src is None else Path(src)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    digest = source_digest(src)
    todo = set(FMUS) if force else set(_stale(out_dir, digest))
    for key, spec in FMUS.items():
        if key not in todo:
            continue
        stem = spec.stem(digest)
        with tempfile.TemporaryDirectory(prefix="mk-fmu-") as tmp:
            work = Path(tmp)
            package = work / f"{stem}_pkg"
            package.mkdir()
            for path in _sources(src):
                shutil.copy2(path, package / path.name)
            script = work / f"{stem}.py"
            script.write_text(_ENTRY.format(package=f"{stem}_pkg", spec=spec))
            built = FmuBuilder.build_FMU(script, dest=work / "out", project_files=[package])
            # Atomic: a concurrent reader sees the old FMU or the new one, never half of one.
            staged = out_dir / f".{spec.filename}.{os.getpid()}.tmp"
            shutil.copyfile(built, staged)
            os.replace(staged, out_dir / spec.filename)
    return {key: out_dir / spec.filename for key, spec in FMUS.items()}


def ensure_fmus(out_dir: Path | None = None, src: Path | None = None) -> dict[str, Path]:
    """Paths of up-to-date FMUs in ``out_dir``, building them in a subprocess if missing or stale.

    The build runs in a separate interpreter because pythonfmu's builder imports
    the model modules and edits ``sys.path`` of the process it runs in.
    """
    out_dir = default_fmu_dir() if out_dir is None else Path(out_dir)
    if _stale(out_dir, source_digest(src)):
        extra = [] if src is None else ["--src", str(src)]
        subprocess.run(
            [sys.executable, "-m", "cosim.build", "--out", str(out_dir), *extra],
            check=True,
            stdout=subprocess.DEVNULL,
        )
    return {key: out_dir / spec.filename for key, spec in FMUS.items()}


def main(argv: list[str] | None = None) -> int:
    """``python build_fmu.py [--out DIR] [--force]``."""
    parser = argparse.ArgumentParser(prog="build_fmu.py", description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=None, help="output folder (default: build/fmu/)")
    parser.add_argument("--force", action="store_true", help="rebuild even if up to date")
    parser.add_argument("--src", type=Path, default=None, help="a copy of fmu_src to build from")
    args = parser.parse_args(argv)
    out_dir = default_fmu_dir() if args.out is None else args.out
    before = set(_stale(out_dir, source_digest(args.src)))
    paths = build_fmus(out_dir, args.src, force=args.force)
    for key, path in paths.items():
        state = "built" if args.force or key in before else "up to date"
        print(f"{path}  ({state})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
