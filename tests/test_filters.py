import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from mavhealth.errors import ConfigError, FilterDivergence
from mavhealth.filters import FILTERS, FilterConfig, UnscentedKF, make_filter
from mavhealth.filters.linalg import chol_lower
from mavhealth.filters.sigma import SigmaPoints, unscented_transform
from mavhealth.model import MAVLINK12, PAPER6, ModelParams, f_d, hover_command
from mavhealth.vehicle import load_profile

UAF = ModelParams.from_profile(load_profile("uaf02e"))


# ---- sigma points -------------------------------------------------------------------------------
@settings(max_examples=60, deadline=None)
@given(n=st.integers(1, 16), alpha=st.floats(0.1, 1.0), kappa=st.one_of(st.none(), st.floats(0.0, 3.0)),
       seed=st.integers(0, 2**31))
def test_sigma_weights_and_moments(n, alpha, kappa, seed):
    try:
        sp = SigmaPoints(n, alpha=alpha, beta=2.0, kappa=kappa)
    except ConfigError:  # n + λ <= 0 is refused, which is correct; nothing else to check
        return
    assert sp.wm.sum() == pytest.approx(1.0, abs=1e-9)
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, n))
    P = A @ A.T + n * np.eye(n)
    x = rng.normal(size=n)
    pts = sp.points(x, chol_lower(P, "P"))
    m, cov, _ = unscented_transform(sp, pts)
    np.testing.assert_allclose(m, x, atol=1e-9 * (1 + np.abs(x).max()))
    # covariance weights reproduce P (w₀ᶜ differs from w₀ᵐ only on a zero deviation)
    np.testing.assert_allclose(cov, P, rtol=1e-8, atol=1e-8)


@given(arrays(float, (5, 3), elements=st.floats(-3, 3)))
def test_angle_mean_across_pi(offsets):
    sp = SigmaPoints(3, alpha=1.0, kappa=0.0)
    pts = np.full((7, 3), np.pi - 0.05)
    pts[1:4, 2] += 0.1  # these cross +π
    pts[1:4, 2] = (pts[1:4, 2] + np.pi) % (2 * np.pi) - np.pi
    m = sp.mean(pts, slice(2, 3))
    assert abs(((m[2] - (np.pi - 0.05 + 0.1 * 3 / 6)) + np.pi) % (2 * np.pi) - np.pi) < 1e-9


# ---- UKF = KF on a linear model ----------------------------------------------------------------------
def test_ukf_equals_kalman_filter_on_linear_model():
    rng = np.random.default_rng(3)
    n, m = 4, 2
    dt = 0.1
    F = np.eye(n) + dt * np.diag(np.ones(n - 1), 1)
    Hm = rng.normal(size=(m, n))
    Q = np.diag([1e-3, 2e-3, 1e-3, 5e-4])
    R = np.diag([0.05, 0.02])
    x0 = rng.normal(size=n)
    P0 = np.eye(n) * 0.5
    ukf = UnscentedKF(x0, P0, Q, R, lambda pts: pts @ F.T, lambda pts: pts @ Hm.T,
                      SigmaPoints(n, alpha=0.5, beta=2.0, kappa=0.0))
    x, P = x0.copy(), P0.copy()
    for _ in range(50):
        y = rng.normal(size=m)
        x, P = F @ x, F @ P @ F.T + Q
        S = Hm @ P @ Hm.T + R
        K = P @ Hm.T @ np.linalg.inv(S)
        x, P = x + K @ (y - Hm @ x), P - K @ S @ K.T
        ukf.predict()
        ukf.update(y)
        np.testing.assert_allclose(ukf.x, x, rtol=1e-9, atol=1e-10)
        np.testing.assert_allclose(ukf.P, P, rtol=1e-9, atol=1e-12)


# ---- the LOE filters on the paper's model -----------------------------------------------------------------
def _paper_run(n_steps=400, fault_at=100, loe1=0.4, seed=0, meas=PAPER6, noise=1e-4):
    """Open-loop trajectory of the paper model near hover with a step LOE on motor 1."""
    rng = np.random.default_rng(seed)
    u0 = hover_command(UAF)
    x = np.zeros(12)
    x[2] = -10
    us, ys, gs = [], [], []
    for k in range(n_steps):
        g = np.array([loe1 if k >= fault_at else 0.0, 0, 0, 0])
        u = u0 * (1 + 0.05 * np.sin(0.05 * k + np.arange(4)))  # excitation
        x = f_d(x, u, g, 0.01, UAF)
        us.append(u)
        gs.append(g)
        ys.append(meas.h(x) + rng.normal(0, noise, meas.dim))
    return np.array(us), np.array(ys), np.array(gs)


def _cfg(meas, noise):
    return FilterConfig(q_loe=1e-4, r=(noise**2,) * meas.dim, q_x=(1e-8,) * 6 + (1e-6,) * 6)


def test_tsukf_agrees_with_augmented_ukf():
    us, ys, _ = _paper_run()
    cfg = _cfg(PAPER6, 1e-4)
    a = make_filter("aukf", UAF, PAPER6, cfg, PAPER6.state_from(ys[0]))
    t = make_filter("tsukf", UAF, PAPER6, cfg, PAPER6.state_from(ys[0]))
    worst = 0.0
    for k in range(1, len(ys)):
        a.step(us[k - 1], 0.01, ys[k])
        t.step(us[k - 1], 0.01, ys[k])
        worst = max(worst, np.abs(a.loe - t.loe).max())
    np.testing.assert_allclose(t.x, a.x, atol=1e-6)
    np.testing.assert_allclose(t.P_loe, a.P_loe, rtol=1e-3, atol=1e-12)
    assert worst < 1e-5, worst


@pytest.mark.parametrize("name", sorted(FILTERS))
@pytest.mark.parametrize("meas", [PAPER6, MAVLINK12], ids=lambda m: m.name)
def test_every_filter_finds_a_step_on_motor_1(name, meas):
    us, ys, gs = _paper_run(meas=meas)
    f = make_filter(name, UAF, meas, _cfg(meas, 1e-4), meas.state_from(ys[0]))
    est = []
    for k in range(1, len(ys)):
        f.step(us[k - 1], 0.01, ys[k])
        est.append(f.loe.copy())
    est = np.array(est)
    assert np.abs(est[20:99]).max() < 0.05  # nothing before the fault (after a short start)
    assert abs(est[-1, 0] - 0.4) < 0.03
    assert np.abs(est[-1, 1:]).max() < 0.03
    assert f.steps == len(ys) - 1
    assert f.loe_std.shape == (4,) and np.all(f.loe_std > 0)


def test_bad_inputs_are_refused():
    f = make_filter("atsukf", UAF, PAPER6, FilterConfig(), np.zeros(12))
    with pytest.raises(ConfigError, match="u"):
        f.step(np.array([0.3, 0.3, np.nan, 0.3]), 0.01, np.zeros(6))
    with pytest.raises(ConfigError, match="y"):
        f.step(np.full(4, 0.3), 0.01, np.zeros(5))
    with pytest.raises(ConfigError, match="dt_s"):
        f.step(np.full(4, 0.3), 0.0, np.zeros(6))
    with pytest.raises(ConfigError, match="filter"):
        make_filter("ekf", UAF, PAPER6, FilterConfig(), np.zeros(12))
    with pytest.raises(ConfigError, match="r"):
        make_filter("tsukf", UAF, MAVLINK12, FilterConfig(), np.zeros(12))  # r has 6 values


def test_lost_positive_definiteness_is_reported():
    f = make_filter("tsukf", UAF, PAPER6, FilterConfig(), np.zeros(12))
    f.P_bar = -np.eye(12)
    with pytest.raises(FilterDivergence, match="positive definite"):
        f.step(np.full(4, 0.3), 0.01, np.zeros(6))
    with pytest.raises(FilterDivergence, match="not finite"):
        chol_lower(np.full((3, 3), np.nan), "P")


@pytest.mark.parametrize("name", sorted(FILTERS))
def test_mask_all_true_is_no_mask_and_masked_outputs_are_ignored(name):
    us, ys, _ = _paper_run(meas=MAVLINK12, n_steps=150)
    cfg = _cfg(MAVLINK12, 1e-4)
    a = make_filter(name, UAF, MAVLINK12, cfg, MAVLINK12.state_from(ys[0]))
    b = make_filter(name, UAF, MAVLINK12, cfg, MAVLINK12.state_from(ys[0]))
    c = make_filter(name, UAF, MAVLINK12, cfg, MAVLINK12.state_from(ys[0]))
    every = np.ones(12, dtype=bool)
    pos_every_other = np.array([True] * 3 + [False] * 3 + [True] * 3 + [False] * 3)
    for k in range(1, len(ys)):
        a.step(us[k - 1], 0.01, ys[k])
        b.step(us[k - 1], 0.01, ys[k], every)
        mask = every if k % 2 else ~pos_every_other
        y = ys[k].copy()
        y[~mask] = np.nan  # what is not measured may be NaN
        c.step(us[k - 1], 0.01, y, mask)
    np.testing.assert_allclose(a.loe, b.loe, atol=1e-12)
    assert np.all(np.isfinite(c.loe)) and np.all(np.isfinite(c.x))
    assert np.abs(c.loe - a.loe).max() < 0.05  # half the position samples: about the same answer
    with pytest.raises(ConfigError, match="mask"):
        c.step(us[0], 0.01, ys[0], np.zeros(12, dtype=bool))


@pytest.mark.parametrize("name", sorted(FILTERS))
def test_reset_state_keeps_the_loe(name):
    us, ys, _ = _paper_run(meas=MAVLINK12, n_steps=300)
    f = make_filter(name, UAF, MAVLINK12, _cfg(MAVLINK12, 1e-4), MAVLINK12.state_from(ys[0]))
    for k in range(1, len(ys)):
        f.step(us[k - 1], 0.01, ys[k])
    loe, P_loe = f.loe.copy(), f.P_loe.copy()
    f.reset_state(MAVLINK12.state_from(ys[-1]))
    np.testing.assert_allclose(f.loe, loe)
    np.testing.assert_allclose(f.P_loe, P_loe)
    np.testing.assert_allclose(f.x, MAVLINK12.state_from(ys[-1]))
    f.step(us[-1], 0.01, ys[-1])
    assert abs(f.loe[0] - 0.4) < 0.05
