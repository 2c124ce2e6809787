"""``results.csv`` and ``sweep.json`` (**contract**, package docstring): written as runs finish, read back."""

from __future__ import annotations

import csv
import io
import json
import os
from pathlib import Path

from cosim.log.files import write_atomically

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
        """Add one row and flush it to disk."""
        self.rows.append(row)
        if self._widen(row):
            self._rewrite()
        else:
            self._writer.writerow(row)
            self._file.flush()

    def sort(self) -> None:
        """Rewrite the file in run order."""
        self.rows.sort(key=lambda r: r.get("run_id", ""))
        self._rewrite()

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


def read_results(path: str | Path) -> tuple[list[str], list[dict[str, str]]]:
    """The header and rows of a results.csv (values as strings).

    A last row cut off by a killed sweep (the file does not end with a newline, or the row has
    fewer fields than the header) is left out: its run counts as not done.
    """
    with open(path, newline="") as f:
        text = f.read()
    reader = csv.DictReader(io.StringIO(text, newline=""))
    rows = list(reader)
    header = list(reader.fieldnames or [])
    if rows and not text.endswith(("\n", "\r")):
        rows.pop()  # written up to the middle of its line
    rows = [r for r in rows if None not in r.values() and None not in r]
    return header, rows


def _write_json(path: Path, data: dict) -> None:
    write_atomically(path, json.dumps(data, indent=2) + "\n")
