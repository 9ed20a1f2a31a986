"""What every LOE filter shares: its configuration and its interface.

Every filter variant is built the same way, ``Filter(model, measurement, config, x0)``, is usable at
once, and is driven by one call per sample::

    filt.step(u, dt_s, y)   # predict over dt with command u (applied since the last sample), update with y

after which ``filt.x`` (12 states), ``filt.P_x``, ``filt.loe``, ``filt.P_loe``, ``filt.adapt`` (the
adaptive factor δ, 1 for non-adaptive filters), ``filt.nis`` (normalised innovation squared) and
``filt.steps`` describe the estimate. Tests and benches are parametrised over :data:`FILTERS`.

Each filter runs its step either in the compiled core or in the numpy reference (``core=`` of the
constructor, ``MAVHEALTH_CORE``; :mod:`mavhealth.filters.compiled`); ``filt.core`` says which. The
compiled core updates the state arrays (``x``, ``loe``, ``P_loe``, …) in place where the reference
rebinds them: copy an array to keep its value past the next step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar, Protocol, cast

import numpy as np
from mypy_extensions import mypyc_attr

from ..errors import ConfigError
from ..model import Measurement, ModelParams
from .compiled import resolve as resolve_core

# Table 2 of the paper (per step of t_s = 0.01 s)
PAPER_Q_X = (1e-5,) * 6 + (1e-8,) * 6
PAPER_R = 1e-7
Q_LOE_MATCHED = 1e-2
Q_LOE_MISMATCHED = 1e-7


# mypyc: a plain Python class (built from user input: its own checks, not mypyc's, refuse bad values)
@mypyc_attr(native_class=False)
@dataclass(frozen=True)
class FilterConfig:
    """Noise and tuning of a filter. Covariances are diagonals, given per step of ``dt_ref_s``.

    With a variable step the process noises scale with ``dt / dt_ref_s`` (a random walk's variance
    grows linearly with time); R does not.

    q_x, r, p0_x are diagonals (length 12, measurement dim, 12); q_loe and p0_loe are one value for
    every motor. window is the paper's M; div_k its K of eq. (45).
    The remaining fields tune the robust ``atsukf`` only (see :mod:`mavhealth.filters.atsukf`).
    """

    q_x: tuple[float, ...] = PAPER_Q_X
    r: tuple[float, ...] = (PAPER_R,) * 6
    q_loe: float = Q_LOE_MATCHED
    p0_x: tuple[float, ...] = (1.0,) * 12
    p0_loe: float = 1e-6
    loe0: float = 0.0
    dt_ref_s: float = 0.01
    alpha: float = 1.0
    beta: float = 2.0
    kappa: float | None = None  # None: the paper's 3 − n
    window: int = 150
    div_k: float = 1.0
    # robust atsukf (mavhealth.filters.atsukf.RobustATSUKF); the last three exist for ablations
    p_false: float = 1e-4
    gate_window: int = 10
    adapt_max: float = 1e6
    adapt_decay: float = 0.0
    gate_reset: bool = True
    scale_window: int = 200
    r_window: int = 100  # 0: R fixed
    constrain_loe: bool = True
    loe_lower: float = 0.0  # the bound's lower end; below 0 where the profile is only approximate

    def __post_init__(self) -> None:
        for name in ("q_x", "r", "p0_x"):
            vals = getattr(self, name)
            if not all(isinstance(v, (int, float)) and math.isfinite(v) and v >= 0 for v in vals):
                raise ConfigError(name, "finite non-negative variances", vals)
        if len(self.q_x) != 12 or len(self.p0_x) != 12:
            raise ConfigError("q_x/p0_x", "12 values", (len(self.q_x), len(self.p0_x)))
        if any(v <= 0 for v in self.r) or any(v <= 0 for v in self.p0_x):
            raise ConfigError("r/p0_x", "strictly positive variances", (self.r, self.p0_x))
        for name in ("q_loe", "p0_loe", "dt_ref_s", "div_k", "adapt_max"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ConfigError(name, "a finite number > 0", v)
        if not 0 < self.p_false < 1:
            raise ConfigError("p_false", "a probability in (0, 1)", self.p_false)
        if not 0 <= self.adapt_decay < 1:
            raise ConfigError("adapt_decay", "a value in [0, 1)", self.adapt_decay)
        if self.window < 2 or self.gate_window < 1:
            raise ConfigError("window/gate_window", "window >= 2 and gate_window >= 1",
                              (self.window, self.gate_window))

    def check_dims(self, meas: Measurement) -> None:
        if len(self.r) != meas.dim:
            raise ConfigError("r", f"{meas.dim} variances for measurement {meas.name!r}", len(self.r))


class RunningFilter(Protocol):
    """What a filter made by :func:`mavhealth.filters.make_filter` offers (the interface of the module
    docstring), for the code that drives one. Not declared on :class:`LoeFilter`: ``x``, ``loe`` and
    ``P_loe`` are attributes of the two-stage filters but read-only properties of the augmented UKF
    (``P_x`` a property of both), which no declaration on the base class fits (and an attribute declared
    there would, compiled with mypyc, be read from the base class's own slot, never the property)."""

    @property
    def x(self) -> np.ndarray: ...
    @property
    def P_x(self) -> np.ndarray: ...
    @property
    def loe(self) -> np.ndarray: ...
    @property
    def P_loe(self) -> np.ndarray: ...
    @property
    def loe_std(self) -> np.ndarray: ...
    @property
    def adapt(self) -> float: ...
    @property
    def nis(self) -> float: ...
    @property
    def steps(self) -> int: ...
    def step(self, u, dt_s, y, mask=None) -> None: ...
    def reset_state(self, x0) -> None: ...
    def loe_std_list(self) -> list[float]: ...


# compiled (mavhealth/_native.py); the augmented UKF (filters/ukf.py), in Python, subclasses it
@mypyc_attr(allow_interpreted_subclasses=True)
class LoeFilter:
    """Interface and shared bookkeeping of the LOE filters."""

    name: ClassVar[str] = "base"

    def __init__(self, model: ModelParams, meas: Measurement, config: FilterConfig, x0: np.ndarray,
                 core: str | None = None):
        config.check_dims(meas)
        x0 = np.asarray(x0, dtype=float)
        if x0.shape != (12,) or not np.all(np.isfinite(x0)):
            raise ConfigError("x0", "12 finite values", x0)
        self.model = model
        self.meas = meas
        self.cfg = config
        self.n_motors = model.n_motors
        self.core = resolve_core(core, meas, self.n_motors)  # "compiled" or "numpy"
        self.steps = 0
        self.adapt = 1.0
        self.nis = 0.0
        self._q_x = np.diag(np.asarray(config.q_x, dtype=float))
        self._q_loe = np.eye(self.n_motors) * config.q_loe
        self._r = np.diag(np.asarray(config.r, dtype=float))

    def _check_inputs(self, u, dt_s, y, mask=None):
        u = np.asarray(u, dtype=float)
        y = np.asarray(y, dtype=float)
        if mask is not None:
            if mask.shape != (self.meas.dim,) or mask.dtype != bool or not mask.any():
                raise ConfigError("mask", f"{self.meas.dim} booleans, at least one True", mask)
            y = np.where(mask, y, 0.0)  # unmeasured outputs may be NaN; they are not used
        # a sum is finite only if every term is (cheaper than isfinite().all() on tiny arrays)
        if u.shape != (self.n_motors,) or not math.isfinite(u.sum()):
            raise ConfigError("u", f"{self.n_motors} finite thrust commands", u)
        if y.shape != (self.meas.dim,) or not math.isfinite(y.sum()):
            raise ConfigError("y", f"{self.meas.dim} finite measurements", y)
        if not (math.isfinite(dt_s) and dt_s > 0):
            raise ConfigError("dt_s", "a finite step > 0", dt_s)
        return u, y, dt_s / self.cfg.dt_ref_s

    # subclasses: step(u, dt_s, y, mask=None) — ``mask`` (bool per output) selects the outputs measured
    # this step, the others are ignored —, reset_state(x0) — restart x keeping the LOE —, and the
    # attributes x, P_x, loe, P_loe

    @property
    def loe_std(self) -> np.ndarray:
        return np.array(self.loe_std_list())

    def loe_std_list(self) -> list[float]:
        """:attr:`loe_std` as a list. Plain floats (every step, four to eight values): the same as
        ``np.sqrt(np.clip(np.diag(P_loe), 0, None))``."""
        p_loe = cast(RunningFilter, self).P_loe  # a subclass's (attribute or property: see RunningFilter)
        diag: list[float] = p_loe.diagonal().tolist()
        out: list[float] = []
        v: float
        for v in diag:  # typed (compiled: unboxed floats)
            out.append(math.sqrt(v) if v > 0.0 else (v if v != v else 0.0))
        return out
