"""Build of the compiled filter core, ``mavhealth.filters._core`` (mavhealth/filters/_core.c).

The project's metadata is in pyproject.toml; this file only adds the C extension, which setuptools builds
at ``pip install .`` and ``pip install -e .`` (into the source tree) with nothing but a C compiler and the
Python headers: the module reads numpy arrays through the buffer protocol, so it needs no numpy headers.

Flags: -O3 for speed, -fno-math-errno (sqrt inlined; no result changes), -ffp-contract=off so that no
compiler or target fuses a multiply and an add (the core must round like the numpy reference it is tested
against), and no -march: the wheel has to run on any x86_64 CPU. If the build fails the filters still
work: mavhealth.filters falls back to the numpy reference.
"""

import sys

from setuptools import Extension, setup

UNIX_FLAGS = ["-O3", "-fno-math-errno", "-ffp-contract=off"]

setup(
    ext_modules=[
        Extension(
            "mavhealth.filters._core",
            sources=["mavhealth/filters/_core.c"],
            extra_compile_args=[] if sys.platform == "win32" else UNIX_FLAGS,
            libraries=[] if sys.platform == "win32" else ["m"],
        )
    ],
)
