"""Build of mavhealth's compiled code: the filter core ``mavhealth.filters._core`` (mavhealth/filters/_core.c)
and the per-step Python modules compiled with mypyc (the list: ``MODULES`` in mavhealth/_native.py).

The project's metadata is in pyproject.toml; this file only adds the C extensions, which setuptools builds
at ``pip install .`` and ``pip install -e .`` (into the source tree) with a C compiler and the Python
headers. The filter core reads numpy arrays through the buffer protocol, so it needs no numpy headers;
mypyc (mypy, a build requirement in pyproject.toml) type-checks the modules and writes their C.

Flags: -O3 for speed, -fno-math-errno (sqrt inlined; no result changes), -ffp-contract=off so that no
compiler or target fuses a multiply and an add — the core must round like the numpy reference it is tested
against, and the compiled modules like the Python source they are compiled from (each float operation
rounded on its own) — and no -march: the wheel has to run on any x86_64 CPU. If the filter core is not
built the filters still work (mavhealth.filters falls back to the numpy reference); a module that fails
to compile fails the build. ``MAVHEALTH_BUILD_NATIVE=0`` builds without the compiled modules (the Python
source runs: the same results, ~15 % slower).

The build records the SHA-256 of each compiled module's source (mavhealth/_native_build.json), so that
an editable checkout edited after its build runs the source instead of stale compiled code.
"""

import ast
import hashlib
import json
import os
import sys
from pathlib import Path

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext

UNIX_FLAGS = ["-O3", "-fno-math-errno", "-ffp-contract=off"]
HERE = Path(__file__).resolve().parent
NATIVE = HERE / "mavhealth" / "_native.py"
# the setup.py commands that build extensions (pip's metadata steps run egg_info / dist_info only: mypyc's
# type check and code generation, ~30 s, run only when something is built)
BUILDS = {"build", "build_ext", "bdist_wheel", "editable_wheel", "install", "develop"}


def _native_constants() -> dict:
    """MODULES, GROUP and BUILD_FILE of mavhealth/_native.py, read without importing the package."""
    tree = ast.parse(NATIVE.read_text())
    wanted = {"MODULES", "GROUP", "BUILD_FILE"}
    return {t.id: ast.literal_eval(node.value) for node in tree.body if isinstance(node, ast.Assign)
            for t in node.targets if isinstance(t, ast.Name) and t.id in wanted}


def _source(module: str) -> Path:
    return HERE.joinpath(*module.split(".")).with_suffix(".py")


def _compiled_modules(consts: dict) -> list:
    from mypyc.build import mypycify

    paths = [str(_source(m).relative_to(HERE)) for m in consts["MODULES"]]
    extensions = mypycify(paths, opt_level="3", group_name=consts["GROUP"])
    if sys.platform != "win32":
        for ext in extensions:
            ext.extra_compile_args = [*ext.extra_compile_args, "-fno-math-errno", "-ffp-contract=off"]
    return extensions


class BuildExt(build_ext):
    """Builds the extensions, then records the sources the compiled modules were built from."""

    def run(self):
        super().run()
        consts = _native_constants()
        if not any(ext.name == consts["GROUP"] + "__mypyc" for ext in self.extensions):
            return
        hashes = {m: hashlib.sha256(_source(m).read_bytes()).hexdigest() for m in consts["MODULES"]}
        root = HERE if self.inplace else Path(self.build_lib)
        out = root / "mavhealth" / consts["BUILD_FILE"]
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps({"modules": hashes}, indent=1, sort_keys=True) + "\n")

    def get_outputs(self):
        consts = _native_constants()
        outputs = super().get_outputs()
        if not self.inplace and any(ext.name == consts["GROUP"] + "__mypyc" for ext in self.extensions):
            outputs.append(str(Path(self.build_lib) / "mavhealth" / consts["BUILD_FILE"]))
        return outputs


ext_modules = [
    Extension(
        "mavhealth.filters._core",
        sources=["mavhealth/filters/_core.c"],
        extra_compile_args=[] if sys.platform == "win32" else UNIX_FLAGS,
        libraries=[] if sys.platform == "win32" else ["m"],
    )
]
if os.environ.get("MAVHEALTH_BUILD_NATIVE", "1") != "0" and BUILDS.intersection(sys.argv[1:]):
    ext_modules += _compiled_modules(_native_constants())

setup(ext_modules=ext_modules, cmdclass={"build_ext": BuildExt})
