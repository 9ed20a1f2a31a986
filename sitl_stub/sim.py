"""The truth simulator: physics + controller + fault schedule + mission + sensor noise + wind.

Time advances in fixed physics steps (default 400 Hz). At every step boundary the controller (at its own
rate, dividing the physics rate) computes the PWM applied during the next step, so a ``sample()`` taken at
a boundary reports exactly the PWM being applied at that instant, together with the true state, the true
LOE and the actual motor thrusts. An emitter pulls samples at any rate dividing the physics rate by calling
``step()`` and ``sample()`` (or ``iter_samples``); ``run()`` collects arrays.

Randomness: ``numpy.random.default_rng`` generators owned by the instance, from ``SeedSequence(seed)``:
one stream for the sensor noise and one for the wind gusts, so sampling more or less often never changes
the flown trajectory.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, fields

import numpy as np

from .controller import Controller, ControllerGains
from .faults import FaultSchedule
from .missions import Mission, hover
from .params import VehicleParams
from .physics import (
    N_STATE,
    PD,
    PE,
    PN,
    QW,
    QX,
    QY,
    QZ,
    VD,
    VE,
    VN,
    WP,
    WQ,
    WR,
    Multirotor,
    euler_from_quat,
    initial_state,
    wrap_pi,
)

__all__ = ["Sample", "SensorNoise", "Simulator", "Trace", "WindModel"]

log = logging.getLogger(__name__)


def _nonneg(owner: str, name: str, v: float) -> None:
    """Raise ValueError unless ``v`` is a finite number >= 0."""
    if isinstance(v, bool) or not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
        raise ValueError(f"{owner}.{name}: expected a finite number >= 0, got {v!r}")


@dataclass(frozen=True)
class SensorNoise:
    """Standard deviations of the white noise added to what the vehicle reports; ``scale`` multiplies all."""

    pos_m: float = 0.02
    vel_m_s: float = 0.02
    euler_rad: float = 0.003
    rates_rad_s: float = 0.01
    scale: float = 1.0

    def __post_init__(self) -> None:
        for f in fields(self):
            _nonneg("SensorNoise", f.name, getattr(self, f.name))

    @classmethod
    def none(cls) -> SensorNoise:
        """No noise at all."""
        return cls(scale=0.0)


@dataclass(frozen=True)
class WindModel:
    """Constant mean wind plus first-order Gauss-Markov gusts per NED axis (std, correlation time)."""

    mean_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_std_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_tau_s: float = 2.0

    def __post_init__(self) -> None:
        for name in ("mean_ned_m_s", "gust_std_ned_m_s"):
            v = tuple(getattr(self, name))
            if len(v) != 3 or not all(isinstance(a, int | float) and math.isfinite(a) for a in v):
                raise ValueError(f"WindModel.{name}: expected 3 finite numbers (N, E, D), got {v!r}")
            object.__setattr__(self, name, tuple(float(a) for a in v))
        if any(s < 0 for s in self.gust_std_ned_m_s):
            raise ValueError(f"WindModel.gust_std_ned_m_s: expected values >= 0, "
                             f"got {self.gust_std_ned_m_s!r}")
        if not (math.isfinite(self.gust_tau_s) and self.gust_tau_s > 0):
            raise ValueError(f"WindModel.gust_tau_s: expected a finite time > 0 s, got {self.gust_tau_s!r}")

    @property
    def gusty(self) -> bool:
        """Whether any gust std is non-zero."""
        return any(s > 0 for s in self.gust_std_ned_m_s)


Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class Sample:
    """One snapshot at a physics step boundary: reported (noisy) values, the applied PWM and the truth."""

    t_s: float
    step: int
    pos_ned_m: Vec3
    vel_ned_m_s: Vec3
    euler_rad: Vec3
    rates_rad_s: Vec3
    pwm_us: tuple[int, ...]
    true_pos_ned_m: Vec3
    true_vel_ned_m_s: Vec3
    true_euler_rad: Vec3
    true_rates_rad_s: Vec3
    true_quat_wxyz: tuple[float, float, float, float]
    loe: tuple[float, ...]
    thrust_n: tuple[float, ...]
    thrust_cmd_n: tuple[float, ...]
    wind_ned_m_s: Vec3
    armed: bool
    on_ground: bool


@dataclass(frozen=True)
class Trace:
    """Samples of a run stacked into arrays (first axis: time). Field names as in ``Sample``."""

    t_s: np.ndarray
    step: np.ndarray
    pos_ned_m: np.ndarray
    vel_ned_m_s: np.ndarray
    euler_rad: np.ndarray
    rates_rad_s: np.ndarray
    pwm_us: np.ndarray
    true_pos_ned_m: np.ndarray
    true_vel_ned_m_s: np.ndarray
    true_euler_rad: np.ndarray
    true_rates_rad_s: np.ndarray
    true_quat_wxyz: np.ndarray
    loe: np.ndarray
    thrust_n: np.ndarray
    thrust_cmd_n: np.ndarray
    wind_ned_m_s: np.ndarray
    armed: np.ndarray
    on_ground: np.ndarray

    @classmethod
    def from_samples(cls, samples: Sequence[Sample]) -> Trace:
        """Stack samples; PWM as uint16 (as SERVO_OUTPUT_RAW carries it), flags as bool."""
        if not samples:
            raise ValueError("Trace.from_samples.samples: expected at least one Sample, got none")
        dtypes = {"step": np.int64, "pwm_us": np.uint16, "armed": bool, "on_ground": bool}
        cols = {}
        for f in fields(Sample):
            arr = np.array([getattr(s, f.name) for s in samples], dtype=dtypes.get(f.name, float))
            arr.flags.writeable = False
            cols[f.name] = arr
        return cls(**cols)

    def __len__(self) -> int:
        return int(self.t_s.shape[0])


class Simulator:
    """Deterministic (per seed) closed-loop multirotor simulation advancing in fixed physics steps."""

    def __init__(self, params: VehicleParams | None = None, faults: FaultSchedule | None = None,
                 mission: Mission | None = None, seed: int = 0, physics_hz: int = 400,
                 noise: SensorNoise | None = None, wind: WindModel | None = None,
                 gains: ControllerGains | None = None, controller_hz: int | None = None) -> None:
        self.params = params if params is not None else VehicleParams()
        n = self.params.n_motors
        self.faults = faults if faults is not None else FaultSchedule(n)
        if self.faults.n_motors != n:
            raise ValueError(f"Simulator.faults: expected a schedule for {n} motors, "
                             f"got one for {self.faults.n_motors}")
        self.mission = mission if mission is not None else hover()
        self.noise = noise if noise is not None else SensorNoise()
        self.wind = wind
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise ValueError(f"Simulator.seed: expected an int >= 0, got {seed!r}")
        self.seed = int(seed)
        if (isinstance(physics_hz, bool) or not isinstance(physics_hz, int)
                or not 400 <= physics_hz <= 100_000):
            raise ValueError(f"Simulator.physics_hz: expected an int in [400, 100000], got {physics_hz!r}")
        self.physics_hz = physics_hz
        controller_hz = physics_hz if controller_hz is None else controller_hz
        if (isinstance(controller_hz, bool) or not isinstance(controller_hz, int) or controller_hz < 50
                or physics_hz % controller_hz):
            raise ValueError(f"Simulator.controller_hz: expected an int >= 50 dividing physics_hz "
                             f"({physics_hz}), got {controller_hz!r}")
        self.controller_hz = controller_hz
        self._ctrl_div = physics_hz // controller_hz
        self.dt_s = 1.0 / physics_hz

        self._body = Multirotor(self.params, self.dt_s)
        self.controller = Controller(self.params, gains, 1.0 / controller_hz)
        noise_ss, wind_ss = np.random.SeedSequence(self.seed).spawn(2)
        self._noise_rng = np.random.default_rng(noise_ss)
        self._wind_rng = np.random.default_rng(wind_ss)

        self._k = 0
        m = self.mission
        self._x = initial_state(m.start_ned_m, m.yaw_rad)
        self._on_ground = not m.start_airborne
        self._kmax = self.params.max_thrust_n
        self._curve = self.params.thrust_curve
        self._wind_mean = self.wind.mean_ned_m_s if self.wind is not None else (0.0, 0.0, 0.0)
        self._gust = [0.0, 0.0, 0.0]
        self._gust_buf: np.ndarray | None = None
        self._gust_i = 0
        if self.wind is not None and self.wind.gusty:
            self._gust_a = math.exp(-self.dt_s / self.wind.gust_tau_s)
            self._gust_b = [s * math.sqrt(1.0 - self._gust_a ** 2) for s in self.wind.gust_std_ned_m_s]
            self._gust = [s * float(z) for s, z in zip(self.wind.gust_std_ned_m_s,
                                                       self._wind_rng.standard_normal(3), strict=True)]
        self._wind_now = tuple(a + b for a, b in zip(self._wind_mean, self._gust, strict=True))

        self._loe = self.faults.loe_list(0.0)
        self._pwm = self.controller.update(self._x, m.setpoint(0.0), self._on_ground)
        self._update_command()
        # Trimmed start: motors already at their commanded thrust, so no start-up transient.
        self._thrust = list(self._cmd) if m.start_airborne else [0.0] * n
        log.debug("Simulator: %d motors, %d Hz physics, %d Hz control, mission %s, seed %d",
                  n, physics_hz, controller_hz, m.name, self.seed)

    # --- time and state -------------------------------------------------------------------------------
    @property
    def t_s(self) -> float:
        """Simulated time since the start (s), exact multiple of the physics step."""
        return self._k / self.physics_hz

    @property
    def step_index(self) -> int:
        """Number of physics steps taken."""
        return self._k

    @property
    def n_motors(self) -> int:
        """Number of motors."""
        return self.params.n_motors

    @property
    def pwm_us(self) -> tuple[int, ...]:
        """PWM applied during the next step."""
        return self._pwm

    @property
    def on_ground(self) -> bool:
        """Ground-contact flag of the last step."""
        return self._on_ground

    @property
    def true_state(self) -> np.ndarray:
        """Copy of the true rigid-body state (indices in ``sitl_stub.physics``)."""
        return np.array(self._x[:N_STATE])

    def steps_per_sample(self, out_hz: float) -> int:
        """Physics steps between samples at ``out_hz``; ValueError unless it divides the physics rate."""
        if isinstance(out_hz, bool) or not isinstance(out_hz, int | float) or not out_hz > 0:
            raise ValueError(f"out_hz: expected a rate > 0 Hz dividing {self.physics_hz}, got {out_hz!r}")
        ratio = self.physics_hz / out_hz
        k = int(round(ratio))
        if k < 1 or abs(ratio - k) > 1e-9:
            raise ValueError(f"out_hz: expected a rate dividing the physics rate {self.physics_hz} Hz, "
                             f"got {out_hz!r}")
        return k

    # --- stepping ---------------------------------------------------------------------------------------
    def _update_command(self) -> None:
        """Commanded thrust of each motor: (1 - loe) * T_max * curve(pwm)."""
        frac = self._curve.fraction_from_pwm
        k = self._kmax
        self._cmd = [(1.0 - l) * k * frac(p) for l, p in zip(self._loe, self._pwm, strict=True)]

    def _advance_wind(self) -> None:
        """One step of the gust process (no-op without gusts)."""
        if self.wind is None or not self.wind.gusty:
            return
        if self._gust_buf is None or self._gust_i >= self._gust_buf.shape[0]:
            self._gust_buf = self._wind_rng.standard_normal((4096, 3))
            self._gust_i = 0
        z = self._gust_buf[self._gust_i]
        self._gust_i += 1
        a = self._gust_a
        self._gust = [a * g + b * float(zz) for g, b, zz in zip(self._gust, self._gust_b, z, strict=True)]
        self._wind_now = tuple(m + g for m, g in zip(self._wind_mean, self._gust, strict=True))

    def step(self, n: int = 1) -> None:
        """Advance ``n`` physics steps."""
        body = self._body
        mission = self.mission
        for _ in range(n):
            self._x, self._thrust, self._on_ground = body.step(
                self._x, self._thrust, self._cmd, self._wind_now, self._on_ground)
            self._k += 1
            t = self._k / self.physics_hz
            self._advance_wind()
            self._loe = self.faults.loe_list(t) if self.faults.specs else self._loe
            if self._k % self._ctrl_div == 0:
                self._pwm = self.controller.update(self._x, mission.setpoint(t), self._on_ground)
            self._update_command()

    def advance_to(self, t_s: float) -> int:
        """Step until the simulated time is the first step boundary >= ``t_s``; returns the steps taken.

        For emitters pacing the simulation against a clock or interleaving messages at several rates.
        """
        if not math.isfinite(t_s):
            raise ValueError(f"advance_to.t_s: expected a finite time, got {t_s!r}")
        target = math.ceil(t_s * self.physics_hz - 1e-9)
        n = max(target - self._k, 0)
        self.step(n)
        return n

    # --- sampling ---------------------------------------------------------------------------------------
    def sample(self) -> Sample:
        """Snapshot at the current step boundary; draws new sensor noise for the reported values."""
        x = self._x
        pos = (x[PN], x[PE], x[PD])
        vel = (x[VN], x[VE], x[VD])
        quat = (x[QW], x[QX], x[QY], x[QZ])
        euler = euler_from_quat(*quat)
        rates = (x[WP], x[WQ], x[WR])
        nz = self.noise
        s = nz.scale
        z = self._noise_rng.standard_normal(12)
        sd = (nz.pos_m * s, nz.vel_m_s * s, nz.euler_rad * s, nz.rates_rad_s * s)
        rp = tuple(a + sd[0] * float(b) for a, b in zip(pos, z[0:3], strict=True))
        rv = tuple(a + sd[1] * float(b) for a, b in zip(vel, z[3:6], strict=True))
        re = (euler[0] + sd[2] * float(z[6]), euler[1] + sd[2] * float(z[7]),
              wrap_pi(euler[2] + sd[2] * float(z[8])))
        rr = tuple(a + sd[3] * float(b) for a, b in zip(rates, z[9:12], strict=True))
        return Sample(
            t_s=self.t_s,
            step=self._k,
            pos_ned_m=rp,  # type: ignore[arg-type]
            vel_ned_m_s=rv,  # type: ignore[arg-type]
            euler_rad=re,
            rates_rad_s=rr,  # type: ignore[arg-type]
            pwm_us=tuple(self._pwm),
            true_pos_ned_m=pos,
            true_vel_ned_m_s=vel,
            true_euler_rad=euler,
            true_rates_rad_s=rates,
            true_quat_wxyz=quat,
            loe=tuple(self._loe),
            thrust_n=tuple(self._thrust),
            thrust_cmd_n=tuple(self._cmd),
            wind_ned_m_s=tuple(self._wind_now),  # type: ignore[arg-type]
            armed=self.mission.armed(self.t_s),
            on_ground=self._on_ground,
        )

    def iter_samples(self, duration_s: float, out_hz: float = 100) -> Iterator[Sample]:
        """Yield samples at ``out_hz`` for ``duration_s``: one now, then one every 1/out_hz.

        The last sample is taken 1/out_hz before the end; afterwards the simulator stands at
        ``t_s + duration_s``, so consecutive calls continue seamlessly.
        """
        k = self.steps_per_sample(out_hz)
        if not (math.isfinite(duration_s) and duration_s >= 0):
            raise ValueError(f"duration_s: expected a finite time >= 0 s, got {duration_s!r}")
        n = int(round(duration_s * out_hz))
        for _ in range(n):
            yield self.sample()
            self.step(k)

    def run(self, duration_s: float, out_hz: float = 100) -> Trace:
        """Simulate ``duration_s`` and return the samples at ``out_hz`` as arrays."""
        return Trace.from_samples(list(self.iter_samples(duration_s, out_hz)))
