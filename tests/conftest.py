"""What the tests share; pytest loads this file before it imports any test module.

- MAVLINK20=1, set here before anything imports pymavlink (``mavhealth.ingest.sources`` sets it too, but a
  test module may import pymavlink first, and ``loopback`` does);
- ``REAL_DATA``, the real logs beside the repository (``../shared/data/real``; CI puts a copy there), and
  ``needs_real_data``, the mark that skips a test when that folder is absent:
  ``from conftest import REAL_DATA, needs_real_data``.

Imports: ``tests/`` has no ``__init__.py``, so pytest puts this folder on the import path (``import
loopback``, ``from conftest import ...``); ``pythonpath`` in pyproject.toml adds the repository root
(``from bench import ...``).
"""

import os
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")

REAL_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real"
needs_real_data = pytest.mark.skipif(not REAL_DATA.is_dir(), reason="../shared/data/real is not there")
