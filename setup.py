"""Build of mavhealth's compiled code: the filter core ``mavhealth.filters._core``
(mavhealth/filters/_core.c), the recording's number printer ``mavhealth.sinks.mcap._fixed``
(mavhealth/sinks/mcap/_fixed.c) and the per-step Python modules compiled with mypyc (the list:
``MODULES`` in mavhealth/_native.py).

The project's metadata is in pyproject.toml; this file only adds the C extensions, which setuptools builds
at ``pip install .`` and ``pip install -e .`` (into the source tree) with a C compiler and the Python
headers. The filter core reads numpy arrays through the buffer protocol, so it needs no numpy headers;
mypyc (mypy, a build requirement in pyproject.toml) type-checks the modules and writes their C.

Flags: -O3 for speed, -fno-math-errno (sqrt inlined; no result changes), -ffp-contract=off so that no
compiler or target fuses a multiply and an add — the core must round like the numpy reference it is tested
against, and the compiled modules like the Python source they are compiled from (each float operation
rounded on its own) — and no -march: the wheel has to run on any x86_64 CPU. If the filter core is not
built the filters still work (mavhealth.filters falls back to the numpy reference), and without
``_fixed`` the MCAP sink prints its numbers in Python (the same bytes); a module that fails
to compile fails the build. ``MAVHEALTH_BUILD_NATIVE=0`` builds without the compiled modules (the Python
source runs: the same results, ~15 % slower).

The build records the SHA-256 of each compiled module's source (mavhealth/_native_build.json), so that
an editable checkout edited after its build runs the source instead of stale compiled code.
"""

import importlib.util
import json
import os
import sys
from pathlib import Path

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext

FP_FLAGS = ["-fno-math-errno", "-ffp-contract=off"]
UNIX_FLAGS = ["-O3", *FP_FLAGS]
HERE = Path(__file__).resolve().parent
# the setup.py commands that build extensions (pip's metadata steps run egg_info / dist_info only: mypyc's
# type check and code generation, ~30 s, run only when something is built)
BUILDS = {"build", "build_ext", "bdist_wheel", "editable_wheel", "install", "develop"}


def _native():
    """mavhealth/_native.py, loaded from its file without importing the package (it needs only the
    standard library): the module list, and the source hashes the package compares at import."""
    spec = importlib.util.spec_from_file_location("mavhealth_native", HERE / "mavhealth" / "_native.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


NATIVE = _native()
SHARED_LIB = NATIVE.GROUP + "__mypyc"  # the extension mypyc makes of the group


def _compiled_modules() -> list:
    from mypyc.build import mypycify

    paths = [str(NATIVE.source_path(m).relative_to(HERE)) for m in NATIVE.MODULES]
    extensions = mypycify(paths, opt_level="3", group_name=NATIVE.GROUP)
    if sys.platform != "win32":
        for ext in extensions:
            ext.extra_compile_args = [*ext.extra_compile_args, *FP_FLAGS]
    return extensions


class BuildExt(build_ext):
    """Builds the extensions, then records the sources the compiled modules were built from."""

    def _record(self) -> Path | None:
        """Where the record of the sources goes (None: no compiled modules in this build)."""
        if not any(ext.name == SHARED_LIB for ext in self.extensions):
            return None
        return (HERE if self.inplace else Path(self.build_lib)) / "mavhealth" / NATIVE.BUILD_FILE

    def run(self):
        super().run()
        out = self._record()
        if out is not None:
            out.parent.mkdir(parents=True, exist_ok=True)
            out.write_text(json.dumps({"modules": NATIVE.source_hashes()}, indent=1, sort_keys=True) + "\n")

    def get_outputs(self):
        out = None if self.inplace else self._record()
        return super().get_outputs() + ([str(out)] if out is not None else [])


ext_modules = [
    Extension(
        "mavhealth.filters._core",
        sources=["mavhealth/filters/_core.c"],
        extra_compile_args=[] if sys.platform == "win32" else UNIX_FLAGS,
        libraries=[] if sys.platform == "win32" else ["m"],
    ),
    Extension(
        "mavhealth.sinks.mcap._fixed",
        sources=["mavhealth/sinks/mcap/_fixed.c"],
        extra_compile_args=[] if sys.platform == "win32" else UNIX_FLAGS,
        libraries=[] if sys.platform == "win32" else ["m"],
    ),
]
if os.environ.get("MAVHEALTH_BUILD_NATIVE", "1") != "0" and BUILDS.intersection(sys.argv[1:]):
    ext_modules += _compiled_modules()

setup(ext_modules=ext_modules, cmdclass={"build_ext": BuildExt})
