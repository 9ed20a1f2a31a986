"""`mavhealth --version` says the version, which filter core runs, which MCAP printer and whether the modules
are compiled."""

import subprocess
import sys

from mavhealth import __version__, _native
from mavhealth.filters.compiled import available
from mavhealth.sinks.mcap.encode import C_PRINTER


def test_version_names_the_release_and_the_filter_core():
    out = subprocess.run([sys.executable, "-m", "mavhealth", "--version"], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0
    assert out.stdout.startswith(f"mavhealth {__version__} (")
    assert ("compiled filter core" in out.stdout) == available()
    assert ("; C MCAP printer;" in out.stdout) == (C_PRINTER is not None)
    assert ("; compiled modules)" in out.stdout) == (_native.mode == "compiled")
    if _native.mode != "compiled":
        assert _native.reason in out.stdout


def test_pymavlinks_mavlink1_all_dialect_is_not_loaded_by_a_run_but_still_there_when_used():
    """mavutil imports pymavlink.dialects.v10.all at its own import (20-30 ms of a run's start);
    mavhealth.dialect makes it lazy: not loaded by a replay's imports, loaded in full when read."""
    code = ("import sys, importlib.util, mavhealth.cli.commands, mavhealth.runner, mavhealth.ingest.sources\n"
            "m = sys.modules['pymavlink.dialects.v10.all']\n"
            "print(type(m) is importlib.util._LazyModule)\n"
            "from pymavlink.dialects.v10 import all as a\n"
            "print(a.MAVLINK_MSG_ID_HEARTBEAT, type(m).__name__, hasattr(a, 'MAVLink'))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["True", "0", "module", "True"]
