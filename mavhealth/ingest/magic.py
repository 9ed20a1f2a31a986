"""Recognising a log by its first bytes (the extension is only a hint)."""

from __future__ import annotations

from pathlib import Path


def file_starts_with(path: str | Path, magic: bytes) -> bool:
    """Whether the file begins with ``magic`` (False if it cannot be read)."""
    try:
        with open(path, "rb") as f:
            return f.read(len(magic)) == magic
    except OSError:
        return False
