"""pymavlink, imported once the way mavhealth needs it: MAVLink 2 and the ardupilotmega dialect.

pymavlink reads ``MAVLINK20`` and ``MAVLINK_DIALECT`` from the environment when it is first imported,
so every module that needs pymavlink's connections or message definitions imports them from here.
"""

import importlib.util
import os
import sys

os.environ.setdefault("MAVLINK20", "1")  # must precede the pymavlink import
os.environ.setdefault("MAVLINK_DIALECT", "ardupilotmega")

# mavutil imports the MAVLink 1 "all" dialect at its import, for pyinstaller's sake (20-30 ms, a tenth
# of a run's imports), and mavhealth never uses it: it is made lazy (the stdlib's LazyLoader), loaded
# in full the first time anything reads from it, so a program beside mavhealth that does still gets it.
_ALL_V10 = "pymavlink.dialects.v10.all"
if _ALL_V10 not in sys.modules and "pymavlink.mavutil" not in sys.modules:
    try:
        _spec = importlib.util.find_spec(_ALL_V10)
    except ImportError:  # pymavlink's own import then fails, and says why
        _spec = None
    if _spec is not None and _spec.loader is not None:
        _spec.loader = importlib.util.LazyLoader(_spec.loader)
        _module = importlib.util.module_from_spec(_spec)
        sys.modules[_ALL_V10] = _module
        _spec.loader.exec_module(_module)
        # on its package too: ``from pymavlink.dialects.v10 import all`` then takes it as it is (looked
        # up in sys.modules, the import system would read its __spec__, which loads it)
        sys.modules[_ALL_V10.rpartition(".")[0]].all = _module

from pymavlink import DFReader, mavutil  # noqa: E402

mavlink = mavutil.mavlink

__all__ = ["DFReader", "mavlink", "mavutil"]
