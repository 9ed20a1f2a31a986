"""The paper's own truth: its model (eq. (1)–(3)) integrated with Euler at t_s, as the authors did,
flown in hover by a small PID controller that does not know the LOE.

Used by ``bench.paper_scenarios``; separate from ``sitl_stub`` (the independent truth) on purpose.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from mavhealth.model import ModelParams, f_d, hover_command, wrap_angle


@dataclass(frozen=True)
class PaperRun:
    t_s: np.ndarray  # (N,) time of each sample
    x_true: np.ndarray  # (N, 12) true state at t
    y: np.ndarray  # (N, 6) noisy measurement [N, E, D, φ, θ, ψ]
    u: np.ndarray  # (N, n) command applied from t[k] to t[k+1]
    loe: np.ndarray  # (N, n) true LOE at t


def run_paper_truth(p: ModelParams, loe_of_t: Callable[[float], np.ndarray], duration_s: float = 60.0,
                    dt_s: float = 0.01, noise_std: float = 1e-7 ** 0.5, seed: int = 0,
                    altitude_m: float = 10.0) -> PaperRun:
    """Hover at ``altitude_m`` under the LOE schedule; measurement noise N(0, noise_std²)."""
    rng = np.random.default_rng(seed)
    n_steps = int(round(duration_s / dt_s))
    x = np.zeros(12)
    x[2] = -altitude_m
    u_hover = hover_command(p)
    pinv = np.linalg.pinv(p.mixer)
    jxx, jyy, jzz = p.inertia_kg_m2
    integ = np.zeros(4)  # integrators on altitude, roll, pitch, yaw
    ts, xs, ys, us, ls = [], [], [], [], []
    for k in range(n_steps + 1):
        t = k * dt_s
        loe = np.asarray(loe_of_t(t), dtype=float)
        # position loop → attitude set-points (small-angle, yaw 0)
        pos_err = np.array([0.0, 0.0, -altitude_m]) - x[0:3]
        acc_n = 1.0 * pos_err[0] - 1.8 * x[6]
        acc_e = 1.0 * pos_err[1] - 1.8 * x[7]
        theta_sp = np.clip(-acc_n / p.g_m_s2, -0.3, 0.3)
        phi_sp = np.clip(acc_e / p.g_m_s2, -0.3, 0.3)
        att_err = np.array([phi_sp - x[3], theta_sp - x[4], wrap_angle(0.0 - x[5])])
        integ[0] += pos_err[2] * dt_s
        integ[1:] += att_err * dt_s
        uz = p.mass_kg * (p.g_m_s2 - (4.0 * pos_err[2] - 3.0 * x[8] + 2.0 * integ[0])) \
            / max(np.cos(x[3]) * np.cos(x[4]), 0.5)
        wn, zeta = 12.0, 0.9
        tau = np.array([jxx, jyy, jzz]) * (wn**2 * att_err - 2 * zeta * wn * x[9:12]
                                           + 0.3 * wn**2 * integ[1:])
        u = np.clip(pinv @ np.array([uz, *tau]), 0.0, 1.0) if k else u_hover.copy()
        y = x[0:6] + rng.normal(0.0, noise_std, 6)
        ts.append(t)
        xs.append(x.copy())
        ys.append(y)
        us.append(u)
        ls.append(loe)
        x = f_d(x, u, loe, dt_s, p)
    return PaperRun(np.array(ts), np.array(xs), np.array(ys), np.array(us), np.array(ls))
