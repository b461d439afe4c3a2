"""Writing a run to disk: ``results.csv``, ``metrics.json`` and ``run.png``, all or nothing.

Files go into a hidden staging folder next to the target and are moved into
place with one ``rename`` at the end, so an interrupted or rejected run leaves
no half-written folder and never touches results already on disk.
"""

from __future__ import annotations

import datetime
import json
import os
import platform
import shutil
from pathlib import Path
from typing import Any

import numpy as np

from .config import ConfigError
from .experiment import RunResult

__all__ = ["OutputFolder", "default_output_dir", "metrics_document", "write_csv", "write_json"]


def default_output_dir(base: Path = Path("results")) -> Path:
    """A new folder ``results/run-YYYYmmdd-HHMMSS[-n]`` that does not exist yet."""
    stamp = datetime.datetime.now().strftime("run-%Y%m%d-%H%M%S")
    candidate = base / stamp
    n = 1
    while candidate.exists():
        n += 1
        candidate = base / f"{stamp}-{n}"
    return candidate


class OutputFolder:
    """A staging folder that becomes ``target`` on :meth:`commit` and vanishes on :meth:`discard`.

    Raises
    ------
    ConfigError
        ``target`` exists and is not an empty folder, or cannot be created.
    """

    def __init__(self, target: Path) -> None:
        self.target = Path(target)
        if self.target.exists() and not (self.target.is_dir() and not any(self.target.iterdir())):
            kind = "folder" if self.target.is_dir() else "file"
            raise ConfigError(
                f"--out {str(self.target)!r} is a {kind} that exists and is not empty; give a new or empty folder"
            )
        self._created: list[Path] = []
        parent = self.target.absolute().parent
        missing = []
        while not parent.exists():
            missing.append(parent)
            parent = parent.parent
        try:
            for folder in reversed(missing):
                folder.mkdir()
                self._created.append(folder)
            self.path = self.target.absolute().parent / f".{self.target.name}.partial-{os.getpid()}"
            self.path.mkdir()
        except OSError as err:
            self._remove_created()
            raise ConfigError(f"--out {str(self.target)!r} cannot be written: {err.strerror}") from None

    def _remove_created(self) -> None:
        for folder in reversed(self._created):
            try:
                folder.rmdir()
            except OSError:
                break

    def commit(self) -> Path:
        """Move the staged files to ``target`` (an empty ``target`` is replaced)."""
        os.replace(self.path, self.target)
        return self.target

    def discard(self) -> None:
        """Remove the staging folder and any parent folders it created."""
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
        "trajectory": result.config.trajectory,
        "config": result.config.to_dict(),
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
