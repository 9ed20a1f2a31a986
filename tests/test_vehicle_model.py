import math

import numpy as np
import pytest

from mavhealth.errors import ConfigError
from mavhealth.model import (
    MAVLINK12,
    PAPER6,
    ModelParams,
    body_rates_to_euler,
    euler_rates_to_body,
    f,
    f_d,
    hover_command,
    loe_jacobian,
    wrap_angle,
)
from mavhealth.vehicle import VehicleProfile, builtin_names, load_profile

BASE = {
    "name": "t", "mass_kg": 1.4, "inertia_kg_m2": [0.02, 0.02, 0.04], "max_thrust_n": 10.0,
    "yaw_moment_m": 0.016, "frame": {"layout": "quad-x", "arm_m": 0.2},
}


def test_builtins_present():
    assert {"uaf02e", "sitl-quad"} <= set(builtin_names())


def test_mixer_equals_paper_eq2():
    p = load_profile("uaf02e")
    K, d, Kpsi = 11.18, 0.225, 0.0161
    s = math.sin(math.pi / 4) * K * d
    c = math.cos(math.pi / 4) * K * d
    eq2 = np.array([
        [K, K, K, K],
        [-s, s, s, -s],
        [c, -c, c, -c],
        [K * Kpsi, K * Kpsi, -K * Kpsi, -K * Kpsi],
    ])
    np.testing.assert_allclose(p.mixer(), eq2, atol=1e-12)


def test_quad_x_follows_ardupilot_px4_numbering():
    p = load_profile("sitl-quad")
    m1, m2, m3, m4 = p.motors
    assert m1.x_m > 0 and m1.y_m > 0 and m1.spin == 1  # front-right CCW
    assert m2.x_m < 0 and m2.y_m < 0 and m2.spin == 1  # rear-left CCW
    assert m3.x_m > 0 and m3.y_m < 0 and m3.spin == -1  # front-left CW
    assert m4.x_m < 0 and m4.y_m > 0 and m4.spin == -1  # rear-right CW


def test_hexa_frame_builds():
    p = VehicleProfile.from_dict({**BASE, "frame": {"layout": "hexa-x", "arm_m": 0.3}})
    assert p.n_motors == 6
    assert np.linalg.matrix_rank(p.mixer()) == 4


@pytest.mark.parametrize("change, field", [
    ({"mass_kg": -1.0}, "mass_kg"),
    ({"mass_kg": float("nan")}, "mass_kg"),
    ({"inertia_kg_m2": [0.02, 0.02]}, "inertia_kg_m2"),
    ({"inertia_kg_m2": [0.02, 0.0, 0.04]}, "inertia_kg_m2.Jyy"),
    ({"max_thrust_n": 1.0}, "max_thrust_n"),
    ({"frame": {"layout": "tri", "arm_m": 0.2}}, "frame.layout"),
    ({"frame": {"layout": "quad-x", "arm_m": -0.2}}, "frame.arm_m"),
    ({"colour": "red"}, "colour"),
])
def test_bad_profiles_name_the_field(change, field):
    with pytest.raises(ConfigError) as err:
        VehicleProfile.from_dict({**BASE, **change})
    assert err.value.field == field


def test_missing_field_is_named():
    data = dict(BASE)
    del data["yaw_moment_m"]
    with pytest.raises(ConfigError, match="yaw_moment_m"):
        VehicleProfile.from_dict(data)


def test_singular_mixer_refused():
    # all four motors on one line through the centre: no pitch authority
    motors = [{"x_m": 0.0, "y_m": y, "spin": s} for y, s in ((0.2, "ccw"), (-0.2, "ccw"),
                                                             (0.1, "cw"), (-0.1, "cw"))]
    data = {k: v for k, v in BASE.items() if k != "frame"} | {"motors": motors}
    with pytest.raises(ConfigError, match="rank"):
        VehicleProfile.from_dict(data)


def test_profile_from_toml_path(tmp_path):
    path = tmp_path / "v.toml"
    path.write_text('name = "x"\nmass_kg = 2.0\ninertia_kg_m2 = [0.03, 0.03, 0.05]\n'
                    'max_thrust_n = 12.0\nyaw_moment_m = 0.02\n[frame]\nlayout = "quad-plus"\narm_m = 0.25\n'
                    '[thrust]\nkind = "ardupilot"\nexpo = 0.5\n')
    p = load_profile(path)
    assert p.mass_kg == 2.0 and p.thrust.expo == 0.5 and p.thrust.spin_min == 0.15
    bad = tmp_path / "bad.toml"
    bad.write_text("name = ")
    with pytest.raises(ConfigError, match="valid TOML"):
        load_profile(bad)
    with pytest.raises(ConfigError, match="built-in"):
        load_profile(tmp_path / "missing.toml")


@pytest.mark.parametrize("name", ["uaf02e", "sitl-quad"])
def test_hover_equilibrium(name):
    p = ModelParams.from_profile(load_profile(name))
    u = hover_command(p)
    np.testing.assert_allclose(u, p.mass_kg * p.g_m_s2 / (4 * p.mixer[0, 0]), rtol=1e-12)
    x = np.zeros(12)
    x[2] = -10.0
    np.testing.assert_allclose(f(x, u, np.zeros(4), p), 0.0, atol=1e-12)
    np.testing.assert_allclose(f_d(x, u, np.zeros(4), 0.01, p), x, atol=1e-12)


def test_loe_jacobian_is_exact():
    p = ModelParams.from_profile(load_profile("uaf02e"))
    rng = np.random.default_rng(1)
    X = rng.normal(0, 0.3, (9, 12))
    u = rng.uniform(0.2, 0.6, 4)
    g = rng.uniform(0, 0.5, 4)
    F = loe_jacobian(X, u, p)
    np.testing.assert_allclose(f(X, u, g, p), f(X, u, 0 * g, p) + np.einsum("kij,j->ki", F, g), atol=1e-12)
    np.testing.assert_allclose(loe_jacobian(X[3], u, p), F[3], atol=1e-14)


def test_loe_signs():
    """Motor 1 (front right, CCW) losing thrust: the vehicle sinks, the right side drops (φ̈ > 0),
    the nose drops (θ̈ < 0) and the missing CCW reaction torque yaws it left (ψ̈ < 0)."""
    p = ModelParams.from_profile(load_profile("uaf02e"))
    u = hover_command(p)
    xd = f(np.zeros(12), u, np.array([0.4, 0, 0, 0]), p)
    assert xd[8] > 0 and xd[9] > 0 and xd[10] < 0 and xd[11] < 0


def test_body_rates_round_trip_and_hover_identity():
    rng = np.random.default_rng(2)
    x = np.zeros((20, 12))
    x[:, 3:6] = rng.uniform(-0.6, 0.6, (20, 3))
    x[:, 9:12] = rng.normal(0, 1, (20, 3))
    pqr = euler_rates_to_body(x)
    np.testing.assert_allclose(body_rates_to_euler(x[:, 3:6], pqr), x[:, 9:12], atol=1e-12)
    level = np.zeros(12)
    level[9:12] = (0.1, -0.2, 0.3)
    np.testing.assert_allclose(euler_rates_to_body(level), (0.1, -0.2, 0.3))


def test_measurements_and_wrap():
    x = np.arange(12, dtype=float) * 0.1
    np.testing.assert_allclose(PAPER6.h(x), x[:6])
    y = MAVLINK12.h(x)
    np.testing.assert_allclose(y[:9], x[:9])
    np.testing.assert_allclose(MAVLINK12.state_from(y), x, atol=1e-12)
    assert wrap_angle(math.pi + 0.1) == pytest.approx(-math.pi + 0.1)
    assert wrap_angle(-math.pi - 0.1) == pytest.approx(math.pi - 0.1)


def test_sensor_noise_from_profile():
    p = load_profile("sitl-quad")
    r = p.sensor_noise.r_diag()
    assert len(r) == 12 and r[0] == pytest.approx(0.02**2) and r[9] == pytest.approx(0.01**2)
    with pytest.raises(ConfigError, match="sensor_noise.pos_m"):
        VehicleProfile.from_dict({**BASE, "sensor_noise": {"pos_m": -1.0}})
    with pytest.raises(ConfigError, match="sensor_noise.colour"):
        VehicleProfile.from_dict({**BASE, "sensor_noise": {"colour": 1.0}})
