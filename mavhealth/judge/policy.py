"""Which motors can be judged, and what explains a motor at its floor.

- A motor commanded to its floor has no observable LOE: thrust × (1 − γ) with no thrust says nothing
  about γ (a quad losing motor 1 drives the opposite motor to its floor, and the filter then puts LOE
  1 on it too).
- A quad that lost a motor is outside the model: once one motor is critical the others are not judged
  for the rest of that flight (hexa- and octocopters keep control and stay judged).
- A motor at its floor is the controller's answer to another motor's loss when another motor, itself
  not at its floor, is weak as the model sees it.
"""

from __future__ import annotations

import math
from typing import Final

import numpy as np

from ..plain import read_floats, read_list

# a critical on the steady basis is confirmed by the output at its top within this long (TopMemory)
TOP_MEMORY_S: Final = 0.5


class TopMemory:
    """Per motor: its output was at the top of its range within the last ``TOP_MEMORY_S``. After a loss
    the controller's demand on the weak motor oscillates about its top (RflyMAD HIL: at the top for
    0.17 s, off it for 0.15 s, back), so "at the top at this very step" would let the confirmation of a
    critical lapse on every swing."""

    def __init__(self) -> None:
        self._seen_s: list[float] | None = None

    def reset(self) -> None:
        self._seen_s = None

    def recently(self, t_s: float, n: int, at_top_now) -> list[bool]:
        """Per motor (a list of bools): at its top now (``at_top_now``, None: not known) or within the
        memory. Plain floats: every step and output frame, four to eight motors."""
        seen = self._seen_s
        if seen is None or len(seen) != n:
            seen = self._seen_s = [-math.inf] * n
        if at_top_now is not None:
            for i, top in enumerate(at_top_now):
                if top:
                    seen[i] = t_s
        limit: float = TOP_MEMORY_S + 1e-9
        return [t_s - s <= limit for s in seen]


def explained_low(fast_loe, critical_levels, floor, top, warning: float, critical: float) -> list[bool]:
    """Motors whose output at the floor is the controller's answer to another motor's loss, as the
    model sees it: another motor, itself not at its floor, whose loss the filter estimates at the
    critical level, or at the warning level while the controller asks all it has of it (its output
    at the top within TOP_MEMORY_S), or whose level is critical. A motor at its floor cannot explain
    another one: its own LOE is unobservable there (the filter often reads 1.0 on it), and a motor
    switched off drives its opposite to the floor too."""
    # plain floats, typed: every output frame, four to eight motors
    g_l: list[float] = read_floats(fast_loe)  # read only: lists as they are
    c_l, f_l, t_l = read_list(critical_levels), read_list(floor), read_list(top)
    n: int = len(g_l)
    if not len(c_l) == len(f_l) == len(t_l) == n:
        raise ValueError(f"explained_low: {n} LOE, {len(c_l)} levels, {len(f_l)} floor, {len(t_l)} top flags")
    weak: list[bool] = []
    n_weak: int = 0
    i: int
    for i in range(n):
        g = g_l[i]
        w = bool(c_l[i]) or ((g >= critical or (g >= warning and bool(t_l[i]))) and not f_l[i])
        weak.append(w)
        n_weak += w
    return [n_weak - w > 0 for w in weak]  # another motor than this one is weak


def observable(loe: np.ndarray, floor) -> np.ndarray:
    """NaN (hold the level) for the motors at their floor (``floor``: bools per motor)."""
    if not any(floor):
        return loe
    loe = np.array(loe, dtype=float)
    loe[np.asarray(floor, dtype=bool)] = np.nan
    return loe


class LostQuad:
    """A quad needs all four motors for attitude control: once one is critical on its LOE, the vehicle
    tumbles out of what the model describes, and the others' LOE follows the tumble (on the simulator
    the two motors beside a dead one read 0.3-1.0 within a second). A hexa or octo flies on, but with
    one motor out the others carry its load in a way the model cannot tell apart (more motors than the
    four moments they balance): on the fast basis two healthy motors of a hexa whose motor 1 was
    switched off read 0.3-0.55 ten seconds later (bench/motor_off.py). So the other motors are held
    (NaN) for the rest of the flight, and the summary says so."""

    def __init__(self, n_motors: int, notes: list[str]):
        self.n_motors = n_motors
        self.notes = notes
        self.motor: int | None = None  # the quad's motor found critical this flight (0-based)

    def reset(self) -> None:
        self.motor = None

    def judged(self, t_s: float, loe: np.ndarray, critical_levels: list[bool], std=None, sigma_k: float = 0.0,
               critical: float = math.inf) -> np.ndarray:
        """The LOE the levels may follow. Before a motor is lost, when several read confidently
        critical at once (LOE − k·σ ≥ ``critical``; the tumble after the first drives the others), only
        the largest is let rise: the others are held this step."""
        if self.motor is None:
            crit = [i for i, c in enumerate(critical_levels) if c]
            if not crit:
                if std is None:
                    return loe
                # in plain floats (NaN compares False: not over): numpy's per-call cost on four values
                # was most of the work
                g_l: list[float] = read_floats(loe)  # read only: lists as they are
                s_l: list[float] = read_floats(std)
                if len(g_l) != len(s_l):
                    raise ValueError(f"LostQuad.judged: {len(g_l)} LOE, {len(s_l)} σ")
                over = [i for i in range(len(g_l)) if g_l[i] - sigma_k * s_l[i] >= critical]
                if len(over) > 1:
                    low = np.asarray(loe, dtype=float) - sigma_k * np.asarray(std, dtype=float)
                    loe = np.array(loe, dtype=float)
                    keep = over[np.argmax(low[over])]
                    loe[np.setdiff1d(over, [keep])] = np.nan
                return loe
            self.motor = crit[0]
            why = ("a quad that lost a motor is outside the model" if self.n_motors == 4 else
                   "with a motor out, how the others share its load is not unique")
            self.notes.append(f"motor {crit[0] + 1} critical at t = {t_s:.2f} s: {why}, so the other motors "
                              "were not judged for the rest of that flight")
        loe = np.array(loe, dtype=float)
        loe[np.arange(len(loe)) != self.motor] = np.nan
        return loe
