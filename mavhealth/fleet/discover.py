"""Which files of the paths given are logs to replay.

A file named on the command line is always taken (its reader is chosen by its content, as ``replay``
does: :func:`mavhealth.ingest.sources.open_log`). A folder is walked recursively (symbolic links to
folders are not followed, so a link loop cannot make the walk endless): a file in it is a log when its
name ends in ``.tlog``, ``.bin`` or ``.ulg`` (any case), or when its content starts like a ULog or a
DataFlash binary log whatever its name (``.log``, ``.px4log``, no extension …). A tlog has no
signature of its own, so a tlog under another name is not found in a folder; name it on the command
line.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

LOG_SUFFIXES = (".tlog", ".bin", ".ulg")


@dataclass(frozen=True)
class Found:
    """``logs``: the files to replay, absolute, each once, in a stable order (the order given, a
    folder's files sorted by path); ``missing``: (path, why) for a path given that is no file or
    folder."""

    logs: tuple[Path, ...]
    missing: tuple[tuple[str, str], ...]


def _is_log(path: Path) -> bool:
    if path.suffix.lower() in LOG_SUFFIXES:
        return True
    from ..ingest.dataflash import looks_like_dataflash
    from ..ingest.ulog import looks_like_ulog

    return looks_like_ulog(path) or looks_like_dataflash(path)


def _walk(folder: Path):
    for root, dirs, files in os.walk(folder, followlinks=False):
        dirs.sort()
        for name in sorted(files):
            p = Path(root) / name
            if p.is_file() and _is_log(p):
                yield p


def find_logs(paths) -> Found:
    """The logs of ``paths`` (files and folders), see the module docstring."""
    logs: list[Path] = []
    seen: set[Path] = set()
    missing: list[tuple[str, str]] = []
    for given in paths:
        p = Path(given)
        if p.is_dir():
            found = sorted(_walk(p))
        elif p.is_file():
            found = [p]
        else:
            missing.append((str(given), "no such file or folder" if not p.exists() else
                            "not a regular file or folder"))
            continue
        for f in found:
            f = f.resolve()
            if f not in seen:
                seen.add(f)
                logs.append(f)
    return Found(tuple(logs), tuple(missing))
