"""What the fleet tests share: the CLI run in-process with its output captured, and a read-only query
of a fleet history."""

from __future__ import annotations

import contextlib
import io
from pathlib import Path

import duckdb

from mavhealth.cli import main


def cli(*argv: str) -> tuple[int, str, str]:
    """``mavhealth ARGV`` in this process: (exit code, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(list(argv))
    return rc, out.getvalue(), err.getvalue()


def query(db: Path, sql: str, params=()) -> list:
    """The rows of ``sql`` on the history ``db``, opened read-only and closed after."""
    con = duckdb.connect(str(db), read_only=True)
    try:
        return con.execute(sql, list(params)).fetchall()
    finally:
        con.close()
