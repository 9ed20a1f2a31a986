"""The independent truth for the benches: a ``sitl_stub`` flight turned into filter inputs.

The estimator sees only what a MAVLink stream carries: the noisy 12 outputs (position, velocity, Euler
angles, body rates) and the integer PWM; it maps PWM to thrust with its own profile's curve and motor lag.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mavhealth.thrust import MotorLag
from mavhealth.vehicle import VehicleProfile
from sitl_stub import SensorNoise, Simulator, VehicleParams, make_mission, parse_faults


@dataclass(frozen=True)
class StubRun:
    t_s: np.ndarray  # (N,)
    y: np.ndarray  # (N, 12) [N, E, D, φ, θ, ψ, Ṅ, Ė, Ḋ, p, q, r], noisy
    pwm_us: np.ndarray  # (N, n) PWM reported at t (applied from t on)
    loe: np.ndarray  # (N, n) true LOE at t
    noise: SensorNoise

    def commands(self, profile: VehicleProfile, dt_s: float) -> np.ndarray:
        """Thrust fractions the filter uses for the step from t[k] to t[k+1] (row k): the profile's
        thrust curve, then its motor lag (mean over the step)."""
        frac = profile.thrust.fraction(self.pwm_us)
        lag = MotorLag(profile.motor_tau_s, frac[0])
        return np.array([lag.advance(row, dt_s) for row in frac])

    def r_diag(self) -> tuple[float, ...]:
        """Measurement variances matching the simulator's sensor noise."""
        n = self.noise
        s = n.scale
        stds = (n.pos_m,) * 3 + (n.euler_rad,) * 3 + (n.vel_m_s,) * 3 + (n.rates_rad_s,) * 3
        return tuple(max((v * s) ** 2, 1e-10) for v in stds)  # floor: a noise-free run still needs R > 0


def run_stub_truth(faults: list[str], duration_s: float = 60.0, out_hz: float = 100.0, seed: int = 0,
                   noise: SensorNoise | None = None, mission: str = "hover", wind=None,
                   params: VehicleParams | None = None) -> StubRun:
    """Fly ``mission`` with the fault specs; ``params`` is the true vehicle (default: the nominal quad)."""
    noise = noise or SensorNoise()
    sim = Simulator(params=params, faults=parse_faults(faults, 4), mission=make_mission(mission, duration_s),
                    seed=seed, noise=noise, wind=wind)
    tr = sim.run(duration_s, out_hz=out_hz)
    y = np.concatenate([tr.pos_ned_m, tr.euler_rad, tr.vel_ned_m_s, tr.rates_rad_s], axis=1)
    return StubRun(np.asarray(tr.t_s), y, np.asarray(tr.pwm_us, dtype=float), np.asarray(tr.loe), noise)
