"""Writing a run to disk: ``results.csv``, ``metrics.json`` and ``run.png``, all or nothing.

Files go into a hidden staging folder next to the target and are moved into
place with one ``rename`` at the end, so an interrupted or rejected run leaves
no half-written folder and never touches results already on disk.
"""

from __future__ import annotations

import datetime
import itertools
import json
import os
import platform
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from .config import ConfigError
from .experiment import RunResult

__all__ = ["OutputFolder", "metrics_document", "write_csv", "write_json"]


def _default_names(base: Path) -> Iterator[Path]:
    stamp = datetime.datetime.now().strftime("run-%Y%m%d-%H%M%S")
    yield base / stamp
    for n in itertools.count(2):
        yield base / f"{stamp}-{n}"


class OutputFolder:
    """A staging folder that becomes ``target`` on :meth:`commit` and vanishes on :meth:`discard`.

    The target is claimed at once (created empty, or an existing empty folder),
    so two runs never pick the same one; the files are written into a hidden
    sibling folder that replaces the empty target in one ``rename``.

    Parameters
    ----------
    target : Path, optional
        Folder for the results; default: a new ``results/run-YYYYmmdd-HHMMSS[-n]``.

    Raises
    ------
    ConfigError
        ``target`` exists and is not an empty folder, or cannot be created.
    """

    def __init__(self, target: Path | None = None) -> None:
        self._created: list[Path] = []
        try:
            if target is None:
                self.target = self._claim_default(Path("results"))
            else:
                self.target = Path(target)
                self._claim(self.target)
            self.path = self.target.absolute().parent / f".{self.target.name}.partial-{os.getpid()}"
            self.path.mkdir()
        except OSError as err:
            self._remove_created()
            shown = str(target if target is not None else "results")
            raise ConfigError(f"--out {shown!r} cannot be written: {err.strerror}") from None
        except BaseException:  # ConfigError, or a signal in the middle: leave nothing behind
            self._remove_created()
            raise

    def _mkdirs(self, folder: Path) -> None:
        missing = []
        while not folder.exists():
            missing.append(folder)
            folder = folder.parent
        for f in reversed(missing):
            f.mkdir()
            self._created.append(f)

    def _claim(self, target: Path) -> None:
        if target.exists():
            if not target.is_dir():
                raise ConfigError(f"--out {str(target)!r} is a file; give a new or empty folder")
            if any(target.iterdir()):
                raise ConfigError(
                    f"--out {str(target)!r} is a folder that exists and is not empty; give a new or empty folder"
                )
            return
        self._mkdirs(target.absolute().parent)
        target.mkdir()  # exclusive: FileExistsError if another run took it first
        self._created.append(target)

    def _claim_default(self, base: Path) -> Path:
        self._mkdirs(base.absolute())
        for candidate in _default_names(base):
            try:
                candidate.mkdir()
            except FileExistsError:
                continue
            self._created.append(candidate)
            return candidate
        raise AssertionError("unreachable")

    def _remove_created(self) -> None:
        for folder in reversed(self._created):
            try:
                folder.rmdir()
            except OSError:
                break

    def commit(self) -> Path:
        """Move the staged files to ``target``, which must still be empty (it is replaced)."""
        os.replace(self.path, self.target)
        return self.target

    def discard(self) -> None:
        """Remove the staging folder and the folders this object created."""
        shutil.rmtree(self.path, ignore_errors=True)
        self._remove_created()


def write_csv(path: Path, result: RunResult) -> None:
    """``results.csv``: column ``time``, then ``instance.variable``; 17 significant digits."""
    sim = result.simulation
    np.savetxt(path, sim.data, delimiter=",", header=",".join(sim.columns), comments="", fmt="%.17g")


def metrics_document(result: RunResult) -> dict[str, Any]:
    """The content of ``metrics.json``: metrics, configuration and the FMUs used."""
    import fmpy
    import pythonfmu

    return {
        **result.metrics,
        "config": result.config.to_dict(),
        "resolved": result.config.resolved(),
        "fmus": result.fmus,
        "versions": {
            "python": platform.python_version(),
            "fmpy": fmpy.__version__,
            "pythonfmu": pythonfmu.__version__,
            "numpy": np.__version__,
        },
    }


def write_json(path: Path, document: dict[str, Any]) -> None:
    """Write ``document`` as indented JSON (non-finite numbers are not valid JSON: None)."""
    path.write_text(json.dumps(document, indent=2, allow_nan=False) + "\n")
