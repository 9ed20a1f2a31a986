"""The layers of the package, as a test: which module may import which (walking the imports with ast).

Data flows one way — a source's records → the monitor (vehicle, alignment, gate, estimator, judgement)
→ events → the session → the sinks — and the numeric core knows nothing of MAVLink, files or the shell.
"""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "mavhealth"

# the numeric core and the judgement: no MAVLink, no files, no sinks, no shell
CORE = ("mavhealth.filters", "mavhealth.model", "mavhealth.thrust", "mavhealth.vehicle", "mavhealth.health",
        "mavhealth.steady", "mavhealth.stream", "mavhealth.ids", "mavhealth.errors", "mavhealth.events",
        "mavhealth.log_vehicle", "mavhealth.identity", "mavhealth.estimate", "mavhealth.judge",
        "mavhealth.config")
OUTSIDE = ("mavhealth.ingest", "mavhealth.sinks", "mavhealth.runner", "mavhealth.cli", "mavhealth.mavproxy",
           "mavhealth.recover", "mavhealth.dialect", "mavhealth.pipeline", "mavhealth.monitor",
           "mavhealth.vehicle_setup", "mavhealth.fleet", "pymavlink", "mcap", "MAVProxy", "duckdb", "dask",
           "distributed")
MONITOR = ("mavhealth.pipeline", "mavhealth.monitor", "mavhealth.vehicle_setup")
SHELLS = ("mavhealth.sinks", "mavhealth.runner", "mavhealth.cli", "mavhealth.mavproxy", "mavhealth.recover",
          "mavhealth.fleet")
RULES = [
    (CORE, OUTSIDE),
    (("mavhealth.ingest",), (*MONITOR, "mavhealth.estimate", "mavhealth.judge", "mavhealth.health",
                             "mavhealth.steady", "mavhealth.stream", *SHELLS, "mcap")),
    (("mavhealth.sinks",), ("mavhealth.ingest", *MONITOR, "mavhealth.runner", "mavhealth.cli",
                            "mavhealth.mavproxy", "mavhealth.recover")),
    (MONITOR, (*SHELLS, "pymavlink", "mcap")),
    (("mavhealth.mavproxy",), ("mavhealth.cli",)),
    # fleets replay through runner/ingest like `replay`; log formats are read only through ingest
    (("mavhealth.fleet",), ("mavhealth.mavproxy", "pymavlink", "pyulog", "mcap")),
    (("sitl_stub",), ("mavhealth",)),
]


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _imports(path: Path) -> set[str]:
    """Every module ``path`` imports, anywhere in it (also inside functions), as absolute names."""
    name = _module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = package.split(".")
            if node.level:
                base = base[:len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            out.add(mod)
            out.update(f"{mod}.{a.name}" for a in node.names)  # `from pkg import module`
    return out


def _under(name: str, prefixes) -> bool:
    return any(name == p or name.startswith(p + ".") for p in prefixes)


FILES = sorted([*PKG.rglob("*.py"), *(ROOT / "sitl_stub").rglob("*.py")])


@pytest.mark.parametrize("path", FILES, ids=lambda p: str(p.relative_to(ROOT)))
def test_imports_follow_the_layers(path):
    name = _module_name(path)
    wrong = []
    for layer, forbidden in RULES:
        if _under(name, layer):
            wrong += [f"{name} imports {m} (layer {layer[0]}…)" for m in sorted(_imports(path))
                      if _under(m, forbidden) and not _under(m, layer)]
    assert not wrong, wrong


def test_the_walker_sees_relative_and_late_imports():
    """The test itself can fail: a function-level relative import is found and resolved."""
    imports = _imports(PKG / "cli" / "commands.py")
    assert "mavhealth.runner" in imports and "mavhealth.ingest.sources" in imports
