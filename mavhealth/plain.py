"""Plain lists for the per-step path: four to eight values a step or an output frame, where numpy's
per-call cost was most of the work (compiled, mavhealth/_native.py: typed lists hold unboxed reads)."""

from __future__ import annotations

from typing import Final

import numpy as np

_NDARRAY: Final = np.ndarray  # read once (a module attribute looked up at each call costs more than the rest)


def float_list(values) -> list[float]:
    """``values`` (a 1-D array or a sequence of numbers) as a new list of Python floats: an array's
    ``tolist()``, else ``float()`` of each (so a typed ``list[float]`` holds what it says)."""
    if isinstance(values, _NDARRAY):
        values = values.tolist()  # Python numbers, then floats of them (an int or bool array's too)
    if isinstance(values, list):
        return [float(v) for v in values]  # compiled: an indexed loop over the list
    return [float(v) for v in values]


def values_list(values) -> list:
    """Four to eight values (an array, a sequence) as a new plain list of what they hold: an array's
    ``tolist()`` (so Python floats and bools), a sequence's elements as they are."""
    if isinstance(values, _NDARRAY):
        return values.tolist()
    return list(values)


def floats_as_they_are(values) -> list[float] | None:
    """``values`` itself when it is a list of floats (every element checked), else None."""
    if not isinstance(values, list):
        return None
    for v in values:
        if type(v) is not float:
            return None
    return values


def read_floats(values) -> list[float]:
    """:func:`float_list`, but a list whose elements are all floats is returned as it is (no copy): for
    a caller that only reads it, every step."""
    same = floats_as_they_are(values)
    return float_list(values) if same is None else same


def read_list(values) -> list:
    """:func:`values_list`, but a list is returned as it is (no copy): for a caller that only reads it."""
    if isinstance(values, list):
        return values
    return values_list(values)
