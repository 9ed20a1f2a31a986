"""Atomic file output: a file appears at its path whole or not at all.

The content goes to a temporary file beside the target (same directory, so the rename cannot cross
file systems) and is renamed over it with ``os.replace`` once complete; on any failure the temporary
file is removed and the target is left as it was. Used by the summary JSON
(:func:`mavhealth.sinks.summary.write_summary`, which also fsyncs) and by ``mavhealth recover``
(:func:`mavhealth.recover.recover`, which streams an MCAP into it).
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import BinaryIO

from mavhealth.errors import MavhealthError, OutputError


@contextmanager
def atomic_output(path: str | os.PathLike, *, durable: bool = True, step_errors: bool = True,
                  unique_tmp: bool = True) -> Iterator[BinaryIO]:
    """A binary file to write ``path``'s new content into; renamed to ``path`` when the block ends.

    The directory is created. The temporary file, in that directory, gets mode 0o666 under the umask
    (as a plain ``open()`` would give); with ``unique_tmp`` it is ``.<name>.<pid>.<random>.tmp``,
    created exclusively, without it ``.<name>.<pid>.tmp``, truncated if it exists (a leftover of a
    killed process that had the same pid). ``durable``: fsync the file before the rename and the
    directory after it (POSIX), so that the rename survives a power loss.

    An ``OSError`` raises :class:`~mavhealth.errors.OutputError` naming ``path`` (one that already is
    a mavhealth error, such as an ``InputError`` from the block, passes as it is); with
    ``step_errors`` its message says which step failed ("cannot create directory …", "cannot create a
    file in …"), without it the ``OSError``'s text alone. Whatever the block raises, the temporary
    file is removed and ``path`` is untouched.
    """
    path = Path(os.fspath(path))
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        why = f"cannot create directory {path.parent}: {exc}" if step_errors else str(exc)
        raise OutputError(path, why) from exc
    if unique_tmp:
        tmp, flags = path.with_name(f".{path.name}.{os.getpid()}.{os.urandom(4).hex()}.tmp"), os.O_EXCL
    else:
        tmp, flags = path.with_name(f".{path.name}.{os.getpid()}.tmp"), os.O_TRUNC
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | flags, 0o666)
    except OSError as exc:
        why = f"cannot create a file in {path.parent}: {exc}" if step_errors else str(exc)
        raise OutputError(path, why) from exc
    try:
        with os.fdopen(fd, "wb") as f:
            yield f
            if durable:
                f.flush()
                os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        if isinstance(exc, OSError) and not isinstance(exc, MavhealthError):
            raise OutputError(path, str(exc)) from exc
        raise
    if durable:
        fsync_dir(path.parent)


def write_atomic(path: str | os.PathLike, data: bytes) -> None:
    """``data`` at ``path``, atomically and durably (:func:`atomic_output` with its defaults)."""
    with atomic_output(path) as f:
        f.write(data)


def fsync_dir(directory: Path) -> None:
    """Makes a rename in ``directory`` durable where the OS allows it (POSIX); elsewhere nothing to do."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
