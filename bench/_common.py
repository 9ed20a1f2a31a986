"""What the bench scripts share: where their results and the real logs are, their command line, and how
``python -m bench.NAME`` starts them."""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import NoReturn

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "bench" / "results"
REAL_DATA = REPO.parent / "shared" / "data" / "real"  # the real logs, beside the repository


def parser(doc: str, *, quick: bool = True, quick_help: str | None = None) -> argparse.ArgumentParser:
    """The bench's arguments: described by the first line of its docstring, with ``--quick`` (a subset)
    unless ``quick`` is False; add its own with ``add_argument`` and ``--out`` with :func:`add_out`."""
    spec = getattr(sys.modules.get("__main__"), "__spec__", None)  # python -m bench.NAME: its usage line
    prog = f"python -m {spec.name}" if spec is not None and spec.name.startswith("bench.") else None
    ap = argparse.ArgumentParser(prog=prog, description=doc.split("\n")[0])
    if quick:
        ap.add_argument("--quick", action="store_true", help=quick_help)
    return ap


def add_out(ap: argparse.ArgumentParser) -> None:
    """``--out``: the folder the bench writes its tables to (default ``bench/results``)."""
    ap.add_argument("--out", type=Path, default=RESULTS)


def start(main: Callable[[list[str]], int]) -> NoReturn:
    """``python -m bench.NAME``: ``main`` with the command line's arguments, its return value the exit code.

    MAVLINK20=1 for the processes the bench starts (the simulator, ``mavhealth``), as
    ``mavhealth.ingest.sources`` sets it on import; a bench that imports pymavlink itself sets it before."""
    os.environ.setdefault("MAVLINK20", "1")
    raise SystemExit(main(sys.argv[1:]))
