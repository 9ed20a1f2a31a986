"""`mavhealth --version` says the version and which filter core runs."""

import subprocess
import sys

from mavhealth import __version__
from mavhealth.filters.compiled import available


def test_version_names_the_release_and_the_filter_core():
    out = subprocess.run([sys.executable, "-m", "mavhealth", "--version"], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0
    assert out.stdout.startswith(f"mavhealth {__version__} (")
    assert ("compiled filter core" in out.stdout) == available()
