"""Writing a run to disk: ``results.csv``, ``metrics.json`` and ``run.png``, all or nothing.

The output folder is claimed at the start by creating a hidden staging folder
``.cosim-partial`` inside it (an exclusive ``mkdir``: of two runs given the same
folder, exactly one gets it, at once).  Files are written there and moved into
the folder at the end, each with a link that never replaces an existing file,
``metrics.json`` last; an interrupted or rejected run removes the staging folder
and whatever folders it created.  The folder itself is never replaced: its inode,
mode and owner stay (a user's shell may be standing in it), and ``--out .``, a
symlink to a folder or a mount point work like any empty folder.
"""

from __future__ import annotations

import datetime
import errno
import itertools
import json
import os
import platform
import shutil
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from .config import ConfigError
from .experiment import RunResult
from .master import Interrupted

__all__ = ["STAGING", "CommitError", "OutputFolder", "metrics_document", "write_csv", "write_json"]

#: Name of the staging folder inside the output folder while a run writes it.
STAGING = ".cosim-partial"
_CSV_BLOCK = 20_000  # rows per block of results.csv (about 0.3 s of writing)
#: Files are moved into place in this order; ``metrics.json`` last says the run is complete.
_COMMIT_ORDER = {"results.csv": 0, "run.png": 1, "metrics.json": 2}


class CommitError(OSError):
    """The staged files could not be moved into the output folder; none of them was (``discard`` them)."""


def _identity(folder: Path) -> tuple[int, int]:
    st = folder.stat()
    return st.st_dev, st.st_ino


def default_names(base: Path, kind: str = "run") -> Iterator[Path]:
    """``base/KIND-YYYYmmdd-HHMMSS``, then the same with ``-2``, ``-3``, ... (the default output folders)."""
    stamp = datetime.datetime.now().strftime(f"{kind}-%Y%m%d-%H%M%S")
    yield base / stamp
    for n in itertools.count(2):
        yield base / f"{stamp}-{n}"


def _folder_error(target: str, reason: str) -> ConfigError:
    """The output folder ``target`` cannot be used: ``parameter`` is ``"out"``, for the caller to phrase."""
    return ConfigError(f"output folder {target!r} {reason}", parameter="out", value=target, reason=reason)


class OutputFolder:
    """An output folder claimed for one run: files go to :attr:`path` until :meth:`commit`.

    Parameters
    ----------
    target : Path, optional
        Folder for the results, new or empty (``.`` and symlinks to folders
        included); default: a new ``results/run-YYYYmmdd-HHMMSS[-n]``.

    Raises
    ------
    ConfigError
        ``target`` is a file, a folder that is not empty, a folder another run is
        writing, or cannot be created or written (one line, nothing left behind).
    """

    def __init__(self, target: Path | None = None) -> None:
        self._created: list[Path] = []  # folders this run made, outermost first
        self._identity: dict[Path, tuple[int, int]] = {}  # and which ones they were (device, inode)
        self.path: Path | None = None
        self._fd: int | None = None
        shown = "results" if target is None else str(target)
        try:
            if target is None:
                self.target = self._claim_default(Path("results"))
            else:
                self.target = Path(target)
                self._claim(self.target)
        except OSError as err:
            self._remove_created()
            raise _folder_error(shown, f"cannot be written: {err.strerror or err}") from None
        except BaseException:  # ConfigError, or a signal in the middle: leave nothing behind
            self._remove_created()
            raise

    def _mkdirs(self, folder: Path) -> None:
        missing = []
        while not folder.is_dir():
            if folder.is_symlink() or (folder.exists() and not folder.is_dir()):  # a file or broken link on the way
                raise NotADirectoryError(errno.ENOTDIR, f"{str(folder)!r} is not a folder")
            missing.append(folder)
            folder = folder.parent
        for f in reversed(missing):
            try:
                f.mkdir()
            except FileExistsError:
                if not f.is_dir():
                    raise
                continue  # another run made it in between: theirs, not ours to remove
            self._created.append(f)
            self._identity[f] = _identity(f)

    def _claim(self, target: Path) -> None:
        if target.is_symlink() and not target.exists():
            raise _folder_error(str(target), "is a symbolic link to a missing folder; give a new or empty folder")
        if target.exists() and not target.is_dir():
            raise _folder_error(str(target), "is a file; give a new or empty folder")
        for above in Path(os.path.abspath(target)).parents:  # realpath would make a broken link's target
            if above.is_symlink() and not above.exists():
                raise NotADirectoryError(errno.ENOTDIR, f"{str(above)!r} is a symbolic link to a missing folder")
        # the folder's real path: symlinks followed, ``..`` after a missing folder read as a path
        # (``missing/../run`` is ``run``, and ``missing`` is not made)
        folder = Path(os.path.realpath(target))
        if not folder.is_dir():
            self._mkdirs(folder)
        staging = folder / STAGING
        try:
            staging.mkdir()  # exclusive: the claim
        except FileExistsError:
            raise _folder_error(
                str(target),
                f"is being written by another run (or one that was killed: then remove {str(staging)!r})",
            ) from None
        self.path = staging
        self._fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)  # follows the folder if it is renamed
        if any(p.name != STAGING for p in folder.iterdir()):
            self._remove_staging()
            raise _folder_error(str(target), "is a folder that exists and is not empty; give a new or empty folder")
        self._folder = folder

    def _claim_default(self, base: Path) -> Path:
        self._mkdirs(Path(os.path.realpath(base)))
        for candidate in default_names(base):
            try:
                candidate.mkdir()
            except FileExistsError:
                continue
            self._created.append(candidate)
            self._identity[candidate] = _identity(candidate)
            self._claim(candidate)
            return candidate
        raise AssertionError("unreachable")

    def _remove_staging(self) -> None:
        """Remove the staging folder, wherever the output folder is now (it may have been renamed)."""
        if self.path is not None and self._fd is not None:
            shutil.rmtree(STAGING, dir_fd=self._fd, ignore_errors=True)
        if self._fd is not None:
            os.close(self._fd)
        self.path, self._fd = None, None

    def _remove_created(self) -> None:
        for folder in reversed(self._created):
            try:
                if _identity(folder) != self._identity[folder]:
                    break  # not the folder this run made: someone replaced it, it is theirs
                folder.rmdir()
            except OSError:
                break
        self._created = []

    def commit(self) -> Path:
        """Move the staged files into the folder, ``metrics.json`` last; returns its real path.

        No file already in the folder is replaced: if one appeared during the run,
        nothing is moved and :class:`CommitError` says so (the files stay in :attr:`path` until
        :meth:`discard`).
        """
        assert self.path is not None
        staging = self.path
        staged = sorted(staging.iterdir(), key=lambda p: (_COMMIT_ORDER.get(p.name, -1), p.name))
        moved: list[tuple[Path, bool]] = []  # (destination, hard link: the staged copy is still there)
        try:
            for p in staged:
                dest = self._folder / p.name
                try:
                    os.link(p, dest)  # never replaces: EEXIST if dest appeared during the run
                    moved.append((dest, True))
                except OSError as err:
                    if err.errno not in (errno.EPERM, errno.ENOTSUP, errno.EOPNOTSUPP, errno.EMLINK, errno.ENOSPC):
                        raise
                    if dest.exists() or dest.is_symlink():  # a file system without hard links
                        raise FileExistsError(errno.EEXIST, os.strerror(errno.EEXIST), str(dest)) from None
                    os.rename(p, dest)
                    moved.append((dest, False))
        except OSError as err:
            for dest, linked in reversed(moved):  # put everything back as it was
                if linked:
                    dest.unlink()
                else:
                    os.rename(dest, staging / dest.name)
            what = f"{Path(err.filename).name} " if err.filename else ""
            raise CommitError(err.errno, f"{what}{err.strerror or err}") from None
        self._remove_staging()
        self._created = []
        return self._folder

    def discard(self) -> None:
        """Remove the staging folder and the folders this object created."""
        self._remove_staging()
        self._remove_created()


def write_csv(path: Path, result: RunResult, should_stop: Callable[[], bool] | None = None) -> None:
    """``results.csv``: column ``time``, then ``instance.variable``; 17 significant digits.

    Written in blocks of rows; ``should_stop`` is asked between blocks and ``True``
    raises :class:`cosim.master.Interrupted` (a long run's CSV takes seconds).
    """
    sim = result.simulation
    with path.open("w") as f:
        f.write(",".join(sim.columns) + "\n")
        for start in range(0, len(sim.data), _CSV_BLOCK):
            if should_stop is not None and should_stop():
                raise Interrupted("while writing results.csv")
            np.savetxt(f, sim.data[start : start + _CSV_BLOCK], delimiter=",", fmt="%.17g")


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
