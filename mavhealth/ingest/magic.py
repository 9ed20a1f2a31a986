"""Recognising a log by its first bytes (the extension is only a hint)."""

from __future__ import annotations

from pathlib import Path

from ..errors import InputError


def checked_file(path: str | Path, expected: str = "a log file") -> Path:
    """``path`` if it is a regular file, else the one-line :class:`InputError` that says it is a
    directory, missing, or something else (``expected``: what it should have been, for the message)."""
    p = Path(path)
    if p.is_dir():
        raise InputError(f"{p}: is a directory: expected {expected}")
    if not p.exists():
        raise InputError(f"{p}: no such file")
    if not p.is_file():
        raise InputError(f"{p}: not a regular file: expected {expected}")
    return p


def checked_log(path: str | Path, max_bytes: int, of: str = "") -> tuple[Path, int]:
    """``(path, size)`` of a log file that exists and is at most ``max_bytes``, else the
    :class:`InputError` every reader gives (``of``: what kind of log, for the message)."""
    p = checked_file(path)
    size = p.stat().st_size
    if size > max_bytes:
        raise InputError(f"{p}: {size} bytes is larger than the {max_bytes} we read{of}")
    return p, size


def file_starts_with(path: str | Path, magic: bytes) -> bool:
    """Whether the file begins with ``magic`` (False if it cannot be read)."""
    try:
        with open(path, "rb") as f:
            return f.read(len(magic)) == magic
    except OSError:
        return False
