"""The truth simulator: physics + controller + fault schedule + mission + sensor noise + wind.

Time advances in fixed physics steps (default 400 Hz). At every step boundary the controller (at its own
rate, dividing the physics rate) computes the PWM applied during the next step, so a ``sample()`` taken at
a boundary reports exactly the PWM being applied at that instant, together with the true state, the true
LOE and the actual motor thrusts. An emitter pulls samples at any rate dividing the physics rate by calling
``step()`` and ``sample()`` (or ``iter_samples``); ``run()`` collects arrays.

Randomness: ``numpy.random.default_rng`` generators owned by the instance, from ``SeedSequence(seed)``:
one stream for the sensor noise and one for the wind gusts (children 0 and 1), so sampling more or less
often never changes the flown trajectory. The optional untidiness has its own children (2: the airframe,
3: the noise of the controller's state estimate, 4: the vibration), so enabling it never changes the
sensor-noise or gust draws.

Untidiness, all off by default (a default run is exactly what it always was):

- ``airframe`` (:mod:`sitl_stub.airframe`): the true body differs from the frame's nominal one (factors,
  motor lag and command delay, CG offset, motor-to-motor thrust spread). The controller is tuned with the
  true body but not the CG offset or the spread, which its rate integrators absorb (an airborne start
  is trimmed: the integrators begin with what holds that airframe level);
- ``estimator`` (:class:`EstimatorModel`): the controller flies on the true state plus white noise
  through a short first-order low-pass, like an autopilot EKF's output (the default with an airframe);
- ``vibration`` (:class:`Vibration`): vibration at the rotors' rotation frequencies on the *reported*
  body rates (and, integrated, on the reported Euler angles), evaluated at the instant of each sample so
  that it aliases at low logging rates as real logs do. The true state and the flight are unchanged.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, fields

import numpy as np

from .airframe import STREAM_ESTIMATOR, STREAM_VIBRATION, Airframe, AirframeSpec, seed_stream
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
    quat_multiply,
    wrap_pi,
)

__all__ = ["EstimatorModel", "Sample", "SensorNoise", "Simulator", "Trace", "Vibration", "WindModel"]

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
class EstimatorModel:
    """The state estimate the controller flies on: true state plus white noise through a first-order low-pass.

    Standard deviations of the noise added at every control period (attitude: a small rotation, rad, per
    body axis) and time constants (s) of the low-pass per group (0: no filtering). :meth:`perfect` (all 0)
    is the true state itself.
    """

    pos_m: float = 0.02
    vel_m_s: float = 0.02
    att_rad: float = 0.002
    rates_rad_s: float = 0.01
    pos_tau_s: float = 0.02
    vel_tau_s: float = 0.015
    att_tau_s: float = 0.008
    rates_tau_s: float = 0.003

    def __post_init__(self) -> None:
        for f in fields(self):
            _nonneg("EstimatorModel", f.name, getattr(self, f.name))

    @classmethod
    def perfect(cls) -> EstimatorModel:
        """The true state: no noise, no filter."""
        return cls(*(0.0 for _ in fields(cls)))

    @property
    def is_perfect(self) -> bool:
        """Whether the estimate is the true state."""
        return all(getattr(self, f.name) == 0 for f in fields(self))


@dataclass(frozen=True)
class Vibration:
    """Rotor vibration on the reported body rates: ``amplitude_rad_s`` per axis (0: off).

    Each rotor vibrates at its rotation frequency, ``hz_at_full_thrust * sqrt(thrust / healthy max)``
    (a rotor's speed goes as the square root of its thrust; 200 Hz at full thrust is ~110 Hz in a hover
    at 30 % thrust), times a per-motor factor within +-``freq_spread``. Per axis the rotors mix with random
    weights (normalised so that the axis has the RMS of a sinusoid of ``amplitude_rad_s``) and phases.
    The reported Euler angles get the integral: amplitude / (2 pi f), about a millisecond's worth.
    """

    amplitude_rad_s: float = 0.0
    hz_at_full_thrust: float = 200.0
    freq_spread: float = 0.03

    def __post_init__(self) -> None:
        for f in fields(self):
            _nonneg("Vibration", f.name, getattr(self, f.name))
        if not self.hz_at_full_thrust > 0:
            raise ValueError(f"Vibration.hz_at_full_thrust: expected a frequency > 0 Hz, "
                             f"got {self.hz_at_full_thrust!r}")
        if self.freq_spread >= 0.5:
            raise ValueError(f"Vibration.freq_spread: expected a fraction in [0, 0.5), "
                             f"got {self.freq_spread!r}")

    @property
    def active(self) -> bool:
        """Whether there is any vibration."""
        return self.amplitude_rad_s > 0


class _StateEstimator:
    """Running state estimate for the controller (:class:`EstimatorModel`), updated every control period."""

    _BLOCK = 4096

    def __init__(self, model: EstimatorModel, dt_s: float, rng: np.random.Generator,
                 x0: Sequence[float]) -> None:
        def alpha(tau: float) -> float:
            return 1.0 - math.exp(-dt_s / tau) if tau > 0 else 1.0

        self.model = model
        self._rng = rng
        self._a = (alpha(model.pos_tau_s), alpha(model.vel_tau_s), alpha(model.att_tau_s),
                   alpha(model.rates_tau_s))
        self._sd = (model.pos_m, model.vel_m_s, model.att_rad, model.rates_rad_s)
        self.x = [float(v) for v in x0[:N_STATE]]
        self._buf: np.ndarray | None = None
        self._i = 0

    def update(self, x: Sequence[float]) -> list[float]:
        """Fold one noisy measurement of the true state ``x`` into the estimate; returns the estimate."""
        if self._buf is None or self._i >= self._buf.shape[0]:
            self._buf = self._rng.standard_normal((self._BLOCK, 12))
            self._i = 0
        z = self._buf[self._i].tolist()
        self._i += 1
        ap, av, aq, aw = self._a
        sp, sv, sq, sw = self._sd
        e = self.x
        for i in range(3):
            e[PN + i] += ap * (x[PN + i] + sp * z[i] - e[PN + i])
            e[VN + i] += av * (x[VN + i] + sv * z[3 + i] - e[VN + i])
            e[WP + i] += aw * (x[WP + i] + sw * z[9 + i] - e[WP + i])
        # Attitude: the true one turned by a small random rotation (body axes), then low-passed.
        h = 0.5 * sq
        qm = quat_multiply((x[QW], x[QX], x[QY], x[QZ]), (1.0, h * z[6], h * z[7], h * z[8]))
        sgn = 1.0 if qm[0] * e[QW] + qm[1] * e[QX] + qm[2] * e[QY] + qm[3] * e[QZ] >= 0.0 else -1.0
        for i, v in zip((QW, QX, QY, QZ), qm, strict=True):
            e[i] += aq * (sgn * v - e[i])
        norm = math.sqrt(e[QW] ** 2 + e[QX] ** 2 + e[QY] ** 2 + e[QZ] ** 2)
        for i in (QW, QX, QY, QZ):
            e[i] /= norm
        return list(e)


class _VibrationState:
    """Rotor phases of :class:`Vibration`, advanced every physics step; evaluated at each sample."""

    def __init__(self, model: Vibration, n_motors: int, dt_s: float, rng: np.random.Generator) -> None:
        self.model = model
        # Fixed draw order: per-motor frequency factors, initial rotor phases, axis weights, axis phases.
        self._fk = [2.0 * math.pi * model.hz_at_full_thrust * (1.0 + model.freq_spread * float(u))
                    for u in rng.uniform(-1.0, 1.0, n_motors)]
        self._phase = [float(v) for v in rng.uniform(0.0, 2.0 * math.pi, n_motors)]
        w = rng.uniform(0.3, 1.0, (3, n_motors))
        w /= np.sqrt((w * w).sum(axis=1, keepdims=True))
        self._w = [[model.amplitude_rad_s * float(v) for v in row] for row in w]
        self._psi = [[float(v) for v in row] for row in rng.uniform(0.0, 2.0 * math.pi, (3, n_motors))]
        self._omega = [0.0] * n_motors  # rad/s of rotor phase at the last step
        self._dt = dt_s

    def advance(self, thrust_fraction: Sequence[float], dt_s: float | None = None) -> None:
        """Rotor speeds from the thrust fractions of their healthy maximum, then ``dt_s`` (default a step)
        of rotation."""
        dt = self._dt if dt_s is None else dt_s
        two_pi = 2.0 * math.pi
        for i, (fk, f) in enumerate(zip(self._fk, thrust_fraction, strict=True)):
            om = fk * math.sqrt(f) if f > 0.0 else 0.0
            self._omega[i] = om
            self._phase[i] = (self._phase[i] + om * dt) % two_pi

    def offsets(self) -> tuple[Vec3, Vec3]:
        """(body-rate offsets rad/s, Euler-angle offsets rad) at this instant."""
        rates = [0.0, 0.0, 0.0]
        angles = [0.0, 0.0, 0.0]
        for a in range(3):
            for ph, om, w, psi in zip(self._phase, self._omega, self._w[a], self._psi[a], strict=True):
                rates[a] += w * math.sin(ph + psi)
                if om > 0.0:
                    angles[a] -= w * math.cos(ph + psi) / om
        return (rates[0], rates[1], rates[2]), (angles[0], angles[1], angles[2])



@dataclass(frozen=True)
class Sample:
    """One snapshot at a physics step boundary: reported (noisy) values, the commanded PWM and the truth.

    ``pwm_us`` is what the controller commands (SERVO_OUTPUT_RAW); with an airframe delay the motors get
    it later, ``thrust_cmd_n`` is the thrust they are driven towards now.
    """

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
    """Deterministic (per seed) closed-loop multirotor simulation advancing in fixed physics steps.

    ``params`` is the frame (default: the nominal quad X). ``airframe``: an :class:`AirframeSpec`
    (realised on ``params`` with this ``seed``) or an already realised :class:`Airframe`; then ``params``
    becomes the true body (:attr:`Airframe.params`), the physics takes the torques about the offset CG,
    each motor's healthy maximum thrust is scaled by its spread factor and the PWM reaches the motors
    after the airframe's delay, and (unless ``gains`` are given) the controller's gains are
    :meth:`ControllerGains.for_actuator_lag` of the motor lag, the delay and the estimate's rate filter.
    ``estimator``: what the controller flies on; None = an :class:`EstimatorModel` () with an airframe,
    the true state without. ``vibration``: rotor vibration on the reported rates and angles (None: none).
    """

    def __init__(self, params: VehicleParams | None = None, faults: FaultSchedule | None = None,
                 mission: Mission | None = None, seed: int = 0, physics_hz: int = 400,
                 noise: SensorNoise | None = None, wind: WindModel | None = None,
                 gains: ControllerGains | None = None, controller_hz: int | None = None,
                 airframe: AirframeSpec | Airframe | None = None, estimator: EstimatorModel | None = None,
                 vibration: Vibration | None = None) -> None:
        base = params if params is not None else VehicleParams()
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise ValueError(f"Simulator.seed: expected an int >= 0, got {seed!r}")
        if isinstance(airframe, AirframeSpec):
            airframe = airframe.realise(base, int(seed))
        elif isinstance(airframe, Airframe):
            if params is not None and airframe.nominal != params:
                raise ValueError("Simulator.airframe: expected an airframe realised on Simulator.params, "
                                 "got one realised on another frame")
        elif airframe is not None:
            raise ValueError(f"Simulator.airframe: expected an AirframeSpec, an Airframe or None, "
                             f"got {airframe!r}")
        self.airframe: Airframe | None = airframe
        """The realised airframe (None: the nominal frame as given)."""
        self.params = airframe.params if airframe is not None else base
        n = self.params.n_motors
        self.faults = faults if faults is not None else FaultSchedule(n)
        if self.faults.n_motors != n:
            raise ValueError(f"Simulator.faults: expected a schedule for {n} motors, "
                             f"got one for {self.faults.n_motors}")
        self.mission = mission if mission is not None else hover()
        self.noise = noise if noise is not None else SensorNoise()
        self.wind = wind
        self.seed = int(seed)
        if estimator is not None and not isinstance(estimator, EstimatorModel):
            raise ValueError(f"Simulator.estimator: expected an EstimatorModel or None, got {estimator!r}")
        if estimator is None:
            estimator = EstimatorModel() if airframe is not None else EstimatorModel.perfect()
        self.estimator = estimator
        if vibration is not None and not isinstance(vibration, Vibration):
            raise ValueError(f"Simulator.vibration: expected a Vibration or None, got {vibration!r}")
        self.vibration = vibration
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

        cg = airframe.cg_offset_m if airframe is not None else (0.0, 0.0)
        self._body = Multirotor(self.params, self.dt_s, cg)
        if airframe is not None and gains is None:  # a vehicle tuned for its own motors
            gains = ControllerGains().for_actuator_lag(
                self.params.motor_time_constant_s + airframe.delay_s + estimator.rates_tau_s)
        self.controller = Controller(self.params, gains, 1.0 / controller_hz)
        noise_ss, wind_ss = np.random.SeedSequence(self.seed).spawn(2)
        self._noise_rng = np.random.default_rng(noise_ss)
        self._wind_rng = np.random.default_rng(wind_ss)

        self._k = 0
        m = self.mission
        self._x = initial_state(m.start_ned_m, m.yaw_rad)
        self._estimator: _StateEstimator | None = None
        if not estimator.is_perfect:
            self._estimator = _StateEstimator(estimator, 1.0 / controller_hz,
                                              np.random.default_rng(seed_stream(self.seed, STREAM_ESTIMATOR)),
                                              self._x)
        self._vib: _VibrationState | None = None
        if vibration is not None and vibration.active:
            self._vib = _VibrationState(vibration, n, self.dt_s,
                                        np.random.default_rng(seed_stream(self.seed, STREAM_VIBRATION)))
        # Per-motor healthy max thrust (None: every motor has params.max_thrust_n) and the command FIFO.
        self._kmax_i = airframe.motor_max_thrust_n if airframe is not None else None
        delay_steps = airframe.delay_steps(physics_hz) if airframe is not None else 0
        self._pwm_fifo: deque[tuple[int, ...]] | None = None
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
        if airframe is not None and m.start_airborne and (
                airframe.cg_offset_m != (0.0, 0.0) or any(f != 1.0 for f in airframe.thrust_factors)):
            self._trim_controller(airframe)  # (else the controller's model is exact: nothing to trim)
        x_ctrl = self._x if self._estimator is None else self._estimator.x
        self._pwm = self.controller.update(x_ctrl, m.setpoint(0.0), self._on_ground)
        self._pwm_applied = self._pwm
        if delay_steps > 0:  # as if the initial command had been given for the whole delay
            self._pwm_fifo = deque([self._pwm] * delay_steps)
        self._update_command()
        # Trimmed start: motors already at their commanded thrust, so no start-up transient.
        self._thrust = list(self._cmd) if m.start_airborne else [0.0] * n
        if self._vib is not None:
            self._vib.advance(self._thrust_fractions(), 0.0)
        log.debug("Simulator: %d motors, %d Hz physics, %d Hz control, mission %s, seed %d%s",
                  n, physics_hz, controller_hz, m.name, self.seed,
                  f", airframe {airframe.spec.to_text() or 'nominal'}" if airframe is not None else "")

    def _trim_controller(self, airframe: Airframe) -> None:
        """Trimmed airborne start: preload the integrators with what holds the airframe level.

        The controller's demand d = (T, L, M, N) whose motor fractions (its own allocation) give the true
        wrench (weight, 0, 0, 0) about the CG with the spread thrusts -- what its integrators would have
        learned in a steady hover before t = 0 (the controller itself is never told the CG or the spread).
        """
        p = self.params
        cx, cy = airframe.cg_offset_m
        geometry = np.array([[1.0 for _ in p.motors],
                             [-(mo.y_m - cy) for mo in p.motors],
                             [mo.x_m - cx for mo in p.motors],
                             [mo.yaw_sign * p.k_yaw_m for mo in p.motors]])
        true_b = geometry * np.array(airframe.motor_max_thrust_n)  # N (m) per unit fraction of each motor
        a = true_b @ self.controller.mixer.allocation
        d = np.linalg.solve(a, np.array([p.weight_n, 0.0, 0.0, 0.0]))
        ixx, iyy, izz = p.inertia_kg_m2
        self.controller.set_trim((d[1] / ixx, d[2] / iyy, d[3] / izz), p.g_m_s2 - d[0] / p.mass_kg)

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
        """PWM the controller commands for the next step (the motors get it after the airframe's delay)."""
        return self._pwm

    @property
    def motor_max_thrust_n(self) -> tuple[float, ...]:
        """Each motor's healthy maximum thrust (N), the spread of the airframe included."""
        if self._kmax_i is not None:
            return self._kmax_i
        return (self._kmax,) * self.n_motors

    @property
    def hover_thrust_fraction(self) -> float:
        """True collective thrust fraction balancing the weight (what ArduPilot learns as MOT_THST_HOVER)."""
        if self.airframe is not None:
            return self.airframe.hover_thrust_fraction
        return self.params.hover_thrust_fraction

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
        """Commanded thrust of each motor: (1 - loe) * T_max,i * curve(pwm applied), once per step.

        With a delay the PWM applied is the command of ``delay`` steps ago (a FIFO at physics rate).
        """
        frac = self._curve.fraction_from_pwm
        fifo = self._pwm_fifo
        if fifo is not None:
            fifo.append(self._pwm)
            self._pwm_applied = fifo.popleft()
        else:
            self._pwm_applied = self._pwm
        kmax = self._kmax_i
        if kmax is None:
            k = self._kmax
            self._cmd = [(1.0 - l) * k * frac(p) for l, p in zip(self._loe, self._pwm_applied, strict=True)]
        else:
            self._cmd = [(1.0 - l) * k * frac(p)
                         for l, k, p in zip(self._loe, kmax, self._pwm_applied, strict=True)]

    def _thrust_fractions(self) -> list[float]:
        """Actual thrust of each motor as a fraction of its healthy maximum."""
        return [t / k for t, k in zip(self._thrust, self.motor_max_thrust_n, strict=True)]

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
        est = self._estimator
        vib = self._vib
        for _ in range(n):
            self._x, self._thrust, self._on_ground = body.step(
                self._x, self._thrust, self._cmd, self._wind_now, self._on_ground)
            self._k += 1
            t = self._k / self.physics_hz
            self._advance_wind()
            self._loe = self.faults.loe_list(t) if self.faults.specs else self._loe
            if self._k % self._ctrl_div == 0:
                x_ctrl = self._x if est is None else est.update(self._x)
                self._pwm = self.controller.update(x_ctrl, mission.setpoint(t), self._on_ground)
            self._update_command()
            if vib is not None:
                vib.advance(self._thrust_fractions())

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
        if self._vib is not None:  # what a gyro on a vibrating frame reports at this instant
            vr, va = self._vib.offsets()
            rr = tuple(a + b for a, b in zip(rr, vr, strict=True))
            re = (re[0] + va[0], re[1] + va[1], wrap_pi(re[2] + va[2]))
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
