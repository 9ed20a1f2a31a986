"""The modules compiled to C with mypyc at install, and whether this process runs them compiled.

A replay step is ~60 Python calls spread flat over the monitor, the judge, the decoder and the sinks
(no function above 3 % of the time but the filter's C core): what is left to gain is the interpreter's
own cost of those calls. mypyc compiles the modules of :data:`MODULES` — the per-step path — from their
unchanged, type-checked source into one C extension (setup.py builds it at ``pip install``, with the C
compiler the filter core needs already): classes become C structs, calls between them C calls. The
Python source stays the reference, and the same source: ``MAVHEALTH_NATIVE=python`` runs it, and
``tests/test_native.py`` replays flights both ways and requires the same events and summaries.

``MAVHEALTH_NATIVE`` (read when ``mavhealth`` is first imported):

- ``auto`` (or unset): the compiled modules when this install has them and they were built from the
  sources on disk. If any of those sources changed since the build (an editable checkout edited after
  ``pip install -e .``), *every* module runs from its source, with one warning: the compiled modules call
  each other directly, so a mix would still run the old code of the edited one.
- ``python``: every module from its source.
- ``compiled``: the compiled modules, or an error saying why they cannot run (not built, or stale).

The build records the SHA-256 of each module's source in :data:`BUILD_FILE` beside this file; without
that file (a checkout never built, or compiled by hand) the sources run.
"""

from __future__ import annotations

import hashlib
import importlib.abc
import importlib.machinery
import importlib.util
import json
import logging
import os
import sys
from pathlib import Path

ENV = "MAVHEALTH_NATIVE"
CHOICES = ("auto", "compiled", "python")
BUILD_FILE = "_native_build.json"  # {"modules": {module: sha256 of its source}} written by setup.py
GROUP = "mavhealth._compiled"  # mypyc's shared library: mavhealth/_compiled__mypyc.<suffix>

# The per-step path (see tests/test_native.py for what else must hold of them: mypyc's rules)
MODULES = (
    "mavhealth.estimate.balance",
    "mavhealth.estimate.estimator",
    "mavhealth.estimate.gate",
    "mavhealth.estimate.running",
    "mavhealth.events",
    "mavhealth.filters.atsukf",
    "mavhealth.filters.base",
    "mavhealth.filters.tsukf",
    "mavhealth.health",
    "mavhealth.ingest.align",
    "mavhealth.ingest.conditioning",
    "mavhealth.ingest.decode",
    "mavhealth.ingest.loss",
    "mavhealth.ingest.raw",
    "mavhealth.ingest.tlog",
    "mavhealth.judge.basis",
    "mavhealth.judge.judge",
    "mavhealth.judge.outputs",
    "mavhealth.judge.policy",
    "mavhealth.monitor",
    "mavhealth.plain",
    "mavhealth.runner",
    "mavhealth.sinks.closing",
    "mavhealth.sinks.mcap._chunks",
    "mavhealth.sinks.mcap._file",
    "mavhealth.sinks.mcap.encode",
    "mavhealth.sinks.mcap.writer",
    "mavhealth.sinks.summary.builder",
    "mavhealth.sinks.summary.sink",
    "mavhealth.steady",
    "mavhealth.stream",
    "mavhealth.thrust",
    "mavhealth.vehicle_setup",
)

log = logging.getLogger("mavhealth")
_PACKAGE_DIR = Path(__file__).resolve().parent

# what select() decided: "compiled" (the compiled modules may load), or "python" and why
mode = "python"
reason = "not selected yet"


def source_path(module: str, root: Path | None = None) -> Path:
    """The source file of one of :data:`MODULES` (``root``: the ``mavhealth`` package directory, by
    default this one)."""
    return (root or _PACKAGE_DIR).joinpath(*module.split(".")[1:]).with_suffix(".py")


def source_hashes(root: Path | None = None) -> dict[str, str]:
    """SHA-256 of each module's source, as the build records them."""
    return {m: hashlib.sha256(source_path(m, root).read_bytes()).hexdigest() for m in MODULES}


def _built() -> dict[str, str] | None:
    try:
        data = json.loads((_PACKAGE_DIR / BUILD_FILE).read_text())
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as exc:
        log.warning("%s: unreadable (%s): running the Python source", BUILD_FILE, exc)
        return None
    modules = data.get("modules") if isinstance(data, dict) else None
    return modules if isinstance(modules, dict) else None


def _decide(choice: str, built: dict[str, str] | None) -> tuple[str, str]:
    """(mode, reason) for a ``MAVHEALTH_NATIVE`` value and the build's record (:func:`_built`)."""
    if choice == "python":
        return "python", f"{ENV}=python"
    if built is None:
        return "python", "this install has no compiled modules"
    try:
        now = source_hashes()
    except OSError as exc:
        return "python", f"cannot read a module's source ({exc})"
    changed = sorted(m for m in MODULES if built.get(m) != now[m])
    if changed:
        names = ", ".join(m.removeprefix("mavhealth.") for m in changed[:4])
        more = f" and {len(changed) - 4} more" if len(changed) > 4 else ""
        return "python", (f"the compiled modules were built from other sources ({names}{more} changed "
                          f"since): rebuild them with `pip install -e .`")
    return "compiled", "built from these sources"


class _SourceFinder(importlib.abc.MetaPathFinder):
    """Imports each of :data:`MODULES` from its ``.py`` file, never from a compiled extension beside it."""

    def find_spec(self, fullname, path=None, target=None):
        if fullname not in _MODULE_SET:
            return None
        for entry in path or ():
            candidate = Path(entry) / (fullname.rpartition(".")[2] + ".py")
            if candidate.is_file():
                return importlib.util.spec_from_file_location(fullname, candidate)
        return None


_MODULE_SET = frozenset(MODULES)
_FINDER = _SourceFinder()


def select() -> None:
    """Decide, from ``MAVHEALTH_NATIVE`` and the build, whether the compiled modules may load; called once by
    ``mavhealth/__init__.py`` before any of them is imported."""
    global mode, reason
    choice = os.environ.get(ENV, "").strip().lower() or "auto"
    if choice not in CHOICES:
        raise ValueError(f"{ENV}={os.environ[ENV]!r}: expected one of {', '.join(CHOICES)}")
    built = None if choice == "python" else _built()
    mode, reason = _decide(choice, built)
    if mode == "python":
        if _FINDER not in sys.meta_path:
            sys.meta_path.insert(0, _FINDER)
        if choice == "compiled":
            raise ImportError(f"{ENV}=compiled: cannot run the compiled modules: {reason}")
        if choice == "auto" and built is not None:  # built, but not from these sources
            log.warning("mavhealth: %s; running the Python source (slower, same results)", reason)


def status() -> dict[str, str]:
    """For each of :data:`MODULES` already imported: ``"compiled"`` or ``"python"``."""
    out = {}
    for name in MODULES:
        module = sys.modules.get(name)
        if module is not None:
            origin = getattr(module, "__file__", "") or ""
            out[name] = "compiled" if origin.endswith(tuple(importlib.machinery.EXTENSION_SUFFIXES)) \
                else "python"
    return out
