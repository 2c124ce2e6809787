"""``results.csv`` and ``sweep.json`` (**contract**, package docstring): written as runs finish, read back."""

from __future__ import annotations

import csv
import io
import json
import os
import stat
from pathlib import Path

from cosim.log.files import CannotWrite, reason, write_atomically

RESULTS_FILE = "results.csv"


MANIFEST_FILE = "sweep.json"


LOGS_DIR = "logs"


STATUS_OK = "ok"


STATUS_FAILED = "failed"


#: Columns after the metric columns of results.csv.
TAIL_COLUMNS = ("wall_s", "worker", "log")


class ResultsTable:
    """results.csv, appended and flushed row by row (module docstring, "Results").

    Columns: ``run_id``, the parameter columns, ``status``, ``error``, the metric columns in the
    order first seen, then :data:`TAIL_COLUMNS` that occur. A row with a column not yet in the
    file (the first ``ok`` row after failed ones brings the metrics) rewrites the file with the
    wider header, atomically.
    """

    def __init__(self, path: Path, params: list[str], rows: list[dict[str, str]] | None = None):
        self.path = path
        self.params = list(params)
        self.rows: list[dict[str, str]] = []
        self.columns = ["run_id", *self.params, "status", "error"]
        self._file = None
        self._failed = False
        for row in rows or []:
            self._widen(row)
            self.rows.append(row)
        self._rewrite()

    def _widen(self, row: dict) -> bool:
        extra = [c for c in row if c not in self.columns]
        if not extra:
            return False
        head = ["run_id", *self.params, "status", "error"]
        others = [c for c in self.columns + extra if c not in head and c not in TAIL_COLUMNS]
        tail = [c for c in TAIL_COLUMNS if c in self.columns or c in extra]
        self.columns = head + others + tail
        return True

    def _rewrite(self) -> None:
        if self._file is not None:
            self._file.close()
        text = io.StringIO(newline="")
        w = csv.DictWriter(text, fieldnames=self.columns, restval="")
        w.writeheader()
        w.writerows(self.rows)
        write_atomically(self.path, text.getvalue())  # never through a link, never onto a device
        fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_NOFOLLOW | os.O_CLOEXEC)
        self._file = open(fd, "a", newline="")
        self._writer = csv.DictWriter(self._file, fieldnames=self.columns, restval="")

    def append(self, row: dict[str, str]) -> None:
        """Add one row and flush it to disk (:class:`~cosim.log.files.CannotWrite` if the disk is
        full: the rows before it stay in the file, a last one cut off is left out when read)."""
        self.rows.append(row)
        try:
            if self._widen(row):
                self._rewrite()
            else:
                self._writer.writerow(row)
                self._file.flush()
        except OSError as e:
            self._failed = True
            raise e if isinstance(e, CannotWrite) else CannotWrite(self.path, reason(e), e.errno) from None

    def sort(self) -> None:
        """Rewrite the file in run order."""
        self.rows.sort(key=lambda r: r.get("run_id", ""))
        self._rewrite()

    def close(self) -> None:
        if self._file is None:
            return
        f, self._file = self._file, None
        try:
            f.close()
        except OSError as e:  # the last flush; after a failed append its error was told already
            if not self._failed:
                raise CannotWrite(self.path, reason(e), e.errno) from None


def _refuse(path, problem: str):
    from .spec import SweepError

    return SweepError(str(path), [problem])


def _read_text(path: Path, what: str) -> str:
    """The text of a regular file in UTF-8 (:class:`SweepError` naming what is wrong otherwise)."""
    from cosim.util.limits import file_kind

    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError as e:
        raise _refuse(path, f"cannot be read: {e.strerror or e}") from None
    mode = os.fstat(fd).st_mode  # the file opened, not the name looked at
    if not stat.S_ISREG(mode):
        os.close(fd)
        raise _refuse(path, f"is {file_kind(mode)}, not a regular file; {what}")
    with open(fd, "rb") as f:
        data = f.read()
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        line = data.count(b"\n", 0, e.start) + 1
        raise _refuse(path, f"line {line}: byte {e.start} is not UTF-8; {what}") from None


def read_results(path: str | Path) -> tuple[list[str], list[dict[str, str]]]:
    """The header and rows of a results.csv (values as strings).

    A last row cut off by a killed sweep (the file does not end with a newline, or the row has
    fewer fields than the header) is left out: its run counts as not done. A file no sweep
    wrote (not a regular file, not UTF-8, a field over the csv module's limit of 131072
    characters, which no field of this project reaches) raises
    :class:`~cosim.sweep.spec.SweepError` and is left as it is.
    """
    what = "cosim sweep writes results.csv as UTF-8 CSV; move it away or choose another folder"
    text = _read_text(Path(path), what)
    reader = csv.DictReader(io.StringIO(text, newline=""))
    try:
        rows = list(reader)
        header = list(reader.fieldnames or [])
    except csv.Error as e:  # a field over the limit, a NUL byte
        raise _refuse(path, f"not a table of this project's: {e}; {what}") from None
    if rows and not text.endswith(("\n", "\r")):
        rows.pop()  # written up to the middle of its line
    rows = [r for r in rows if None not in r.values() and None not in r]
    return header, rows


def read_manifest(path: str | Path) -> dict | None:
    """sweep.json as written by :func:`cosim.sweep.run_sweep` (None if there is none).

    Raises :class:`~cosim.sweep.spec.SweepError` for a file no sweep wrote: not a regular file,
    not JSON, not an object, or a ``"parameters"`` that is not a list of names.
    """
    path = Path(path)
    if not os.path.lexists(path):
        return None
    what = "cosim sweep writes sweep.json as a JSON object; remove it to go by results.csv's header alone"
    try:
        data = json.loads(_read_text(path, what))
    except ValueError as e:
        raise _refuse(path, f"is not JSON ({e}); {what}") from None
    if not isinstance(data, dict):
        kind = {list: "a JSON list", str: "a JSON string"}.get(type(data), f"a JSON {type(data).__name__}")
        raise _refuse(path, f"is {kind}, not an object; {what}")
    params = data.get("parameters")
    if params is not None and not (isinstance(params, list) and all(isinstance(p, str) for p in params)):
        shown = json.dumps(params)
        shown = shown if len(shown) <= 60 else shown[:57] + "..."
        raise _refuse(path, f'"parameters" is {shown}, not a list of parameter names; {what}')
    return data


def _write_json(path: Path, data: dict) -> None:
    write_atomically(path, json.dumps(data, indent=2) + "\n")
