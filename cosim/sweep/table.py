"""The sweep's table: one row per point, a CSV that is valid after every row, Parquet at the end.

Each row is written with one ``write`` system call of a whole line to a file opened
for appending: a process killed at any moment (SIGKILL included) leaves whole
rows only.  A line cut short by a crash of the machine itself is dropped when the
table is read back (:func:`read_rows`).

Every row carries the point's digest (:func:`point_digest`): the FMUs' contents,
the fully resolved configuration and the metric window (and, with ``--predict``, that
the row carries the prediction: a row without it is not current for ``--predict``).  ``--resume`` keeps a row
only if its digest is the one its point has now; other rows move to
``superseded.csv`` (never deleted) and their points run again.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import os
import re
import zipfile
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from ..mk_metrics import METRIC_NAMES
from .predicted import BOOLEAN_COLUMNS, NOTE, PREDICTED_COLUMNS

__all__ = [
    "TABLE",
    "TableWriter",
    "columns_for",
    "fmu_digest",
    "point_digest",
    "read_rows",
    "write_parquet",
]

TABLE = "points.csv"
SUPERSEDED = "superseded.csv"
_HEAD = ("point", "name")
_TAIL = ("status", "reason", "wall_time", "digest")
_TEXT = frozenset(("name", "status", "reason", "digest", NOTE))
#: What PythonFMU writes anew at every build of the same sources: the time, and a GUID made from it
_GENERATED = re.compile(rb'\s+(?:generationDateAndTime|guid)="[^"]*"')


def columns_for(inputs: Sequence[str], predict: bool = False) -> list[str]:
    """The table's columns for a study whose inputs are ``inputs`` (``predict``: and the prediction's)."""
    return [*_HEAD, *inputs, *_TAIL, *METRIC_NAMES, *(PREDICTED_COLUMNS if predict else ())]


def fmu_digest(fmus: Mapping[str, Path]) -> str:
    """A digest of the FMUs' contents: every member of every archive (its name and bytes), by instance.

    The archives' own timestamps and the model description's generation time and GUID (PythonFMU
    makes a new one at every build) do not enter, so FMUs rebuilt from the same sources digest
    alike, and any change to a source, the binary or the rest of the model description changes it.
    """
    h = hashlib.sha256()
    for instance in sorted(fmus):
        h.update(instance.encode() + b"\0")
        with zipfile.ZipFile(fmus[instance]) as zf:
            for info in sorted(zf.infolist(), key=lambda i: i.filename):
                if info.is_dir():
                    continue
                data = zf.read(info)
                if info.filename == "modelDescription.xml":
                    data = _GENERATED.sub(b"", data)
                h.update(info.filename.encode() + b"\0" + hashlib.sha256(data).digest())
    return h.hexdigest()[:16]


def point_digest(fmus: str, config_digest: str, window: tuple[float, float] | None, predict: bool = False) -> str:
    """The digest of one point: the FMUs' (:func:`fmu_digest`), its configuration's, its metric window.

    ``predict``: the row carries the prediction too (its digest differs; without, it is the digest it always was).
    """
    items: list[Any] = [fmus, config_digest, list(window) if window else None]
    text = json.dumps([*items, "predict"] if predict else items)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value)  # round-trips exactly
    return str(value)


def _line(columns: Sequence[str], row: Mapping[str, Any]) -> bytes:
    buffer = io.StringIO()
    csv.writer(buffer, lineterminator="\n").writerow([_cell(row.get(c)) for c in columns])
    return buffer.getvalue().encode("utf-8")


def _parse(column: str, text: str) -> Any:
    if column in _TEXT:
        return text
    if text == "":
        return None
    if column in BOOLEAN_COLUMNS and text in ("True", "False"):
        return text == "True"
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


class TableWriter:
    """Appends rows to the table at ``path``; a new table gets its header first (and must not exist)."""

    def __init__(self, path: Path, columns: Sequence[str], *, new: bool) -> None:
        self.path = Path(path)
        self.columns = list(columns)
        flags = os.O_WRONLY | os.O_APPEND | (os.O_CREAT | os.O_EXCL if new else 0)
        self._fd = os.open(self.path, flags, 0o644)
        if new:
            self._write(_line(self.columns, dict(zip(self.columns, self.columns, strict=True))))

    def _write(self, data: bytes) -> None:
        written = os.write(self._fd, data)
        if written != len(data):  # a full disk: a short write would leave half a row
            os.ftruncate(self._fd, os.lseek(self._fd, 0, os.SEEK_END) - written)
            raise OSError(28, "No space left on device", str(self.path))

    def append(self, row: Mapping[str, Any]) -> None:
        """Write ``row`` as one whole line."""
        self._write(_line(self.columns, row))

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1

    def __enter__(self) -> TableWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_rows(path: Path) -> tuple[list[str], list[dict[str, Any]], bool]:
    """The table's columns and rows (numbers as numbers, empty cells as None), and whether a cut line was dropped."""
    data = Path(path).read_bytes()
    cut = bool(data) and not data.endswith(b"\n")
    if cut:
        data = data[: data.rfind(b"\n") + 1]
    reader = csv.reader(io.StringIO(data.decode("utf-8")))
    try:
        columns = next(reader)
    except StopIteration:
        return [], [], cut
    rows = []
    for cells in reader:
        if len(cells) != len(columns):
            raise ValueError(f"a row of {len(cells)} cells in a table of {len(columns)} columns")
        rows.append({c: _parse(c, v) for c, v in zip(columns, cells, strict=True)})
    return columns, rows, cut


def rewrite(path: Path, columns: Sequence[str], rows: Iterable[Mapping[str, Any]]) -> None:
    """Replace the table at ``path`` by ``rows`` at once (a temporary file renamed over it)."""
    temporary = path.with_name(f".{path.name}.tmp")
    with open(temporary, "wb") as f:
        f.write(_line(columns, dict(zip(columns, columns, strict=True))))
        for row in rows:
            f.write(_line(columns, row))
        f.flush()
        os.fsync(f.fileno())
    os.replace(temporary, path)


def append_superseded(folder: Path, columns: Sequence[str], rows: Sequence[Mapping[str, Any]]) -> None:
    """Keep ``rows`` (no longer current) in ``superseded.csv`` of ``folder``, header first if it is new.

    A ``superseded.csv`` of other columns (of a sweep with or without ``--predict`` before) is rewritten
    first with the columns of both, its rows kept.
    """
    if not rows:
        return
    path = folder / SUPERSEDED
    new = not path.exists()
    if not new:
        old_columns, old_rows, _cut = read_rows(path)
        if old_columns != list(columns):
            columns = [*old_columns, *(c for c in columns if c not in old_columns)]
            rewrite(path, columns, old_rows)
    with open(path, "ab") as f:
        if new:
            f.write(_line(columns, dict(zip(columns, columns, strict=True))))
        for row in rows:
            f.write(_line(columns, row))
        f.flush()
        os.fsync(f.fileno())


def write_parquet(path: Path, columns: Sequence[str], rows: Sequence[Mapping[str, Any]]) -> bool:
    """``rows`` as Parquet at ``path`` (renamed into place when complete); False if pyarrow is not installed."""
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return False
    arrays = {}
    for column in columns:
        values = [row.get(column) for row in rows]
        kinds = {type(v) for v in values if v is not None}
        if kinds and kinds <= {bool}:
            arrays[column] = pa.array(values, type=pa.bool_())
        elif kinds <= {int}:
            arrays[column] = pa.array(values, type=pa.int64())
        elif kinds <= {int, float}:
            arrays[column] = pa.array([None if v is None else float(v) for v in values], type=pa.float64())
        else:
            arrays[column] = pa.array([None if v is None else str(v) for v in values], type=pa.string())
    temporary = path.with_name(f".{path.name}.tmp")
    pq.write_table(pa.table(arrays), temporary)
    os.replace(temporary, path)
    return True
