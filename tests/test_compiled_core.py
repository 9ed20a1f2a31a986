"""The compiled filter core (mavhealth/filters/_core.c) against the numpy reference, step by step.

Every filter runs both implementations on the same inputs over a whole flight with a fault — a sitl_stub
flight of the quad (12 and 6 outputs, with and without partial masks) and a hexa on the paper's model —
and x, P_x, γ̂, P^γ, NIS and δ must agree to ~1e-10 at every step (relative to the quantity's scale).
The extension must be built for these tests (``pip install -e .`` builds it); they fail, not skip, if it
is not, so that a broken build cannot pass unnoticed. Nothing here asserts on time.
"""

import dataclasses
import math
import subprocess
import sys

import numpy as np
import pytest

from bench.stub_truth import run_stub_truth
from mavhealth.errors import ConfigError, FilterDivergence
from mavhealth.filters import FILTERS, FilterConfig, compiled, make_filter
from mavhealth.filters.chi2 import chi2_isf
from mavhealth.model import MAVLINK12, PAPER6, Measurement, ModelParams, f_d, hover_command
from mavhealth.vehicle import Motor, load_profile

TOL = 1e-10
# atsukf-paper's δ runs away (to 1e12 and more on these flights, by design: see PaperATSUKF); with
# δ·Q^γ ~ 1e5 against P^γ ~ 0.1 its step cancels catastrophically and the reference itself changes by
# ~4e-8 when its inputs change by one rounding (test_the_runaway_is_ill_conditioned_in_numpy_alone).
# After δ first exceeds RUNAWAY, that filter is held to SHADOW_FACTOR times the largest difference so far
# between the reference and a "shadow" reference fed the measurements changed by ~1e-16 (no less than
# TOL), and the factorisation that fails first may differ (a pivot cancelled to ~0), not the step.
RUNAWAY = 1e6
SHADOW_FACTOR = 1000.0
NAMES = sorted(FILTERS)
QUAD_PROFILE = load_profile("sitl-quad")
QUAD = ModelParams.from_profile(QUAD_PROFILE)


def _need_extension():
    assert compiled.available(), "mavhealth.filters._core is not built: run `pip install -e .` (make)"


@pytest.fixture(autouse=True)
def _auto_core(monkeypatch):
    monkeypatch.delenv(compiled.ENV, raising=False)


# ---- inputs ------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def quad_flight():
    """6 s sitl_stub hover, 40 % loss on motor 1 at 3 s (the simulator, its own controller and noise)."""
    run = run_stub_truth(["1:step:0.4@3"], 6.0, seed=1)
    return run.t_s, run.commands(QUAD_PROFILE, 0.01), run.y, run.r_diag()


def _hexa():
    profile = dataclasses.replace(QUAD_PROFILE, motors=tuple(
        Motor.from_arm(a, 0.25, s) for a, s in zip(range(0, 360, 60), (1, -1) * 3, strict=True)))
    model = ModelParams.from_profile(profile)
    return dataclasses.replace(model, trim_rad_s2=(0.02, -0.01, 0.003))  # the trim terms of f too


def _open_loop(model, meas, n_steps=400, fault_at=150, motor=2, loss=0.3, seed=0, noise=1e-3):
    """The paper's model flown open loop near hover with an excitation, as tests/test_filters.py does."""
    rng = np.random.default_rng(seed)
    u0 = hover_command(model)
    n = model.n_motors
    x = np.zeros(12)
    x[2] = -10
    us, ys = [], []
    for k in range(n_steps):
        g = np.zeros(n)
        g[motor] = loss if k >= fault_at else 0.0
        u = u0 * (1 + 0.05 * np.sin(0.05 * k + np.arange(n)))
        x = f_d(x, u, g, 0.01, model)
        us.append(u)
        ys.append(meas.h(x) + rng.normal(0, noise, meas.dim))
    return np.full(n_steps, 0.01), np.array(us), np.array(ys)


def _masks(dim, n_steps, kind):
    if kind is None:
        return [None] * n_steps
    pos = np.zeros(dim, dtype=bool)
    pos[:3] = True
    every = np.ones(dim, dtype=bool)
    if kind == "all-true":
        return [every] * n_steps
    # position alone every third step, everything but position on the next, then everything
    return [(pos, ~pos, every)[k % 3] for k in range(n_steps)]


# ---- comparison --------------------------------------------------------------------------------------
def _state(f):
    return {"x": np.array(f.x), "P_x": np.array(f.P_x), "loe": np.array(f.loe), "P_loe": np.array(f.P_loe),
            "nis": f.nis, "adapt": f.adapt}


def _errors(a, b):
    out = {}
    for key in a:
        va, vb = np.asarray(a[key], float), np.asarray(b[key], float)
        if key.startswith("P"):  # covariances: relative to their largest entry
            scale = max(np.abs(va).max(), 1e-300)
        else:  # estimates, NIS, δ: relative where large
            scale = np.maximum(1.0, np.abs(va))
        out[key] = float(np.max(np.abs(va - vb) / scale))
    return out


def _agree(a, b, k, name, allow=None):
    for key, err in _errors(a, b).items():
        tol = TOL if allow is None else max(TOL, SHADOW_FACTOR * allow[key])
        assert err <= tol, f"{name}: {key} differs by {err:.2e} (relative, allowed {tol:.1e}) at step {k}"


def _run_both(name, model, meas, cfg, dts, us, ys, masks, x0=None):
    """Step the numpy and compiled filters together; returns both and per-step info of the reference."""
    x0 = meas.state_from(ys[0]) if x0 is None else x0
    ref = make_filter(name, model, meas, cfg, x0, core="numpy")
    fast = make_filter(name, model, meas, cfg, x0, core="compiled")
    assert ref.core == "numpy" and fast.core == "compiled"
    assert fast._core is not None and ref._core is None
    shadow = make_filter(name, model, meas, cfg, x0, core="numpy") if name == "atsukf-paper" else None
    ys_shadow = ys * (1 + 1e-16 * np.random.default_rng(0).standard_normal(ys.shape))
    allow = None  # the shadow's differences (largest so far), once the runaway started
    pinned = adapted = 0
    runaway = None
    for k in range(1, len(ys)):
        y = ys[k].copy()
        mask = masks[k]
        if mask is not None:
            y[~mask] = np.nan  # unmeasured outputs may be NaN: neither implementation may read them
        errs = []
        for f in (ref, fast):
            try:
                f.step(us[k - 1], dts[k - 1], y, mask)
                errs.append(None)
            except FilterDivergence as exc:
                errs.append(str(exc))
        if runaway is None:
            assert errs[0] == errs[1], f"{name}: step {k}: numpy {errs[0]!r}, compiled {errs[1]!r}"
        else:
            assert (errs[0] is None) == (errs[1] is None), f"{name}: step {k}: {errs}"
        if errs[0] is not None:
            return ref, fast, {"steps": k, "diverged": errs[0], "pinned": pinned, "adapted": adapted,
                               "runaway": runaway}
        if shadow is not None:
            try:
                shadow.step(us[k - 1], dts[k - 1], np.where(np.isnan(y), np.nan, ys_shadow[k]), mask)
                if runaway is not None:
                    e = _errors(_state(ref), _state(shadow))
                    allow = e if allow is None else {key: max(allow[key], e[key]) for key in e}
            except FilterDivergence:
                shadow = None  # it diverged a step early: the allowance stays at its last value
        _agree(_state(ref), _state(fast), k, name, allow)
        if runaway is None and ref.adapt > RUNAWAY:
            runaway = k
            allow = {key: 0.0 for key in _state(ref)}
        pinned += int(np.sum(ref.loe == cfg.loe_lower) >= 2)  # the projection pinned two motors at once
        adapted += int(ref.adapt > 1.0)
    assert fast.steps == ref.steps == len(ys) - 1
    return ref, fast, {"steps": len(ys) - 1, "diverged": None, "pinned": pinned, "adapted": adapted,
                       "runaway": runaway}


# ---- whole flights -----------------------------------------------------------------------------------
@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("meas", [MAVLINK12, PAPER6], ids=lambda m: m.name)
@pytest.mark.parametrize("masks", [None, "partial"])
def test_quad_flight_agrees(quad_flight, name, meas, masks):
    _need_extension()
    t_s, u, y, r = quad_flight
    cfg = FilterConfig(r=r[:meas.dim], q_loe=1e-7)
    ys = np.ascontiguousarray(y[:, :meas.dim])
    ref, fast, info = _run_both(name, QUAD, meas, cfg, np.diff(t_s), u, ys, _masks(meas.dim, len(ys), masks))
    if name != "atsukf-paper":
        assert info["runaway"] is None and info["diverged"] is None  # held to TOL over the whole flight
        assert abs(fast.loe[0] - 0.4) < 0.1  # the fault is found (by both: they agree)
    if name == "atsukf":
        assert info["diverged"] is None
        assert info["adapted"] > 0  # the divergence test fired and the nnls matching ran on both paths
        assert info["pinned"] > 0  # the LOE box projection with several motors pinned at 0


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("meas", [MAVLINK12, PAPER6], ids=lambda m: m.name)
def test_hexa_with_trim_agrees(name, meas):
    _need_extension()
    model = _hexa()
    dts, us, ys = _open_loop(model, meas)
    # P0 = 1e-3 I: with P0 = I against R = 1e-6 the first update cancels 1 − (1 − 1e-6) and both
    # implementations (each against itself too) keep only ~1e-10 of P's digits
    cfg = FilterConfig(q_loe=1e-4, r=(1e-6,) * meas.dim, q_x=(1e-8,) * 6 + (1e-6,) * 6, loe_lower=-0.05,
                       p0_x=(1e-3,) * 12)
    ref, fast, info = _run_both(name, model, meas, cfg, dts, us, ys, _masks(meas.dim, len(ys), "partial"))
    assert fast.n_motors == 6
    if name != "atsukf-paper":
        assert info["runaway"] is None and info["diverged"] is None


def test_the_runaway_is_ill_conditioned_in_numpy_alone(quad_flight):
    """Why the runaway allowance: the reference against itself with the measurements changed by ~1e-16."""
    t_s, u, y, r = quad_flight
    cfg = FilterConfig(r=r, q_loe=1e-7)
    y2 = y * (1 + 1e-16 * np.random.default_rng(0).standard_normal(y.shape))
    a, b = (make_filter("atsukf-paper", QUAD, MAVLINK12, cfg, MAVLINK12.state_from(y[0]), core="numpy")
            for _ in range(2))
    worst_before = worst_after = 0.0
    for k in range(1, len(y)):
        a.step(u[k - 1], 0.01, y[k])
        b.step(u[k - 1], 0.01, y2[k])
        err = np.abs(a.P_x - b.P_x).max() / np.abs(a.P_x).max()
        if a.adapt > RUNAWAY:
            worst_after = max(worst_after, err)
        elif worst_after == 0.0:
            worst_before = max(worst_before, err)
    assert worst_before < TOL < 1e-9 < worst_after


def test_a_mask_of_every_output_is_no_mask(quad_flight):
    _need_extension()
    t_s, u, y, r = quad_flight
    cfg = FilterConfig(r=r, q_loe=1e-7)
    _run_both("atsukf", QUAD, MAVLINK12, cfg, np.diff(t_s), u, y, _masks(12, len(y), "all-true"))


def test_variable_steps_agree(quad_flight):
    """dt varies (q_scale ≠ 1): a jittery 100 Hz stream with a dropped sample."""
    _need_extension()
    t_s, u, y, r = quad_flight
    rng = np.random.default_rng(5)
    dts = 0.01 * (1 + 0.3 * rng.uniform(-1, 1, len(t_s)))
    dts[100] = 0.02
    cfg = FilterConfig(r=r, q_loe=1e-7)
    for name in NAMES:
        _run_both(name, QUAD, MAVLINK12, cfg, dts, u, y, [None] * len(y))


def test_projection_with_a_lower_bound_below_zero(quad_flight):
    _need_extension()
    t_s, u, y, r = quad_flight
    cfg = FilterConfig(r=r, q_loe=1e-6, loe_lower=-1e-3)
    ref, fast, info = _run_both("atsukf", QUAD, MAVLINK12, cfg, np.diff(t_s), u, y, [None] * len(y))
    assert info["pinned"] > 0


# ---- failures ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("bad", [-1.0, np.nan])
def test_a_covariance_that_is_not_spd_raises_the_same_divergence(name, bad):
    _need_extension()
    msgs = []
    for core in ("numpy", "compiled"):
        f = make_filter(name, QUAD, PAPER6, FilterConfig(), np.zeros(12), core=core)
        if name == "aukf":
            f._ukf.P = np.eye(16) * bad
        else:
            f.P_bar = np.eye(12) * bad
        before = np.array(f.loe)
        with pytest.raises(FilterDivergence) as exc:
            f.step(np.full(4, 0.3), 0.01, np.zeros(6))
        msgs.append(str(exc.value))
        np.testing.assert_array_equal(f.loe, before)  # nothing was changed
    assert msgs[0] == msgs[1]
    assert ("not finite" if np.isnan(bad) else "is not positive definite (Cholesky failed at column 1)") \
        in msgs[1]


def test_a_failure_in_a_later_factorisation_names_it():
    """P̄ fine but P^γ not: the second factorisation of the step fails, on both paths alike."""
    _need_extension()
    msgs = []
    for core in ("numpy", "compiled"):
        f = make_filter("tsukf", QUAD, MAVLINK12, FilterConfig(r=(1e-6,) * 12), np.zeros(12), core=core)
        f.P_loe = np.diag([1e-6, 1e-6, -1.0, 1e-6])
        with pytest.raises(FilterDivergence) as exc:
            f.step(np.full(4, 0.3), 0.01, np.zeros(12))
        msgs.append(str(exc.value))
    assert msgs[0] == msgs[1] and "P^γ (predicted)" in msgs[0] and "column 3" in msgs[0]


@pytest.mark.parametrize("name", NAMES)
def test_bad_inputs_raise_the_reference_errors(name):
    _need_extension()
    cases = [(np.array([0.3, 0.3, np.nan, 0.3]), 0.01, np.zeros(6), None),
             (np.full(3, 0.3), 0.01, np.zeros(6), None),
             (np.full(4, 0.3), 0.01, np.zeros(5), None),
             (np.full(4, 0.3), 0.0, np.zeros(6), None),
             (np.full(4, 0.3), math.inf, np.zeros(6), None),
             (np.full(4, 0.3), 0.01, np.full(6, np.nan), np.array([True] + [False] * 5)),
             (np.full(4, 0.3), 0.01, np.zeros(6), np.zeros(6, dtype=bool)),
             (np.full(4, 0.3), 0.01, np.zeros(6), np.ones(6, dtype=int))]
    for u, dt, y, mask in cases:
        got = []
        for core in ("numpy", "compiled"):
            f = make_filter(name, QUAD, PAPER6, FilterConfig(), np.zeros(12), core=core)
            with pytest.raises(ConfigError) as exc:
                f.step(u, dt, y, mask)
            got.append(str(exc.value))
            assert f.steps == 0
        assert got[0] == got[1]


@pytest.mark.parametrize("name", NAMES)
def test_inputs_of_other_types_are_converted_as_the_reference_does(name):
    _need_extension()
    fs = [make_filter(name, QUAD, PAPER6, FilterConfig(), np.zeros(12), core=c)
          for c in ("numpy", "compiled")]
    y = [0.0, 0.0, -0.001, 0.0, 0.0, 0.0]
    for f in fs:
        f.step([0.3, 0.3, 0.3, 0.3], 0.01, y)  # lists
        f.step(np.full(4, 0.3, dtype=np.float32), np.float64(0.01), np.asarray(y, dtype=np.float32))
        f.step(np.full(8, 0.3)[::2], 1, np.asarray(y))  # a strided u, an int dt
    _agree(_state(fs[0]), _state(fs[1]), 3, name)


def test_reset_state_and_assigned_arrays_are_used(quad_flight):
    """The compiled step reads the filter's arrays at every call: rebinding them works as in numpy."""
    _need_extension()
    t_s, u, y, r = quad_flight
    cfg = FilterConfig(r=r, q_loe=1e-7)
    fs = [make_filter("atsukf", QUAD, MAVLINK12, cfg, MAVLINK12.state_from(y[0]), core=c)
          for c in ("numpy", "compiled")]
    for k in range(1, 200):
        for f in fs:
            f.step(u[k - 1], 0.01, y[k])
            if k == 100:
                f.reset_state(MAVLINK12.state_from(y[k]))
            if k == 150:
                f.P_loe = f.P_loe * 2.0
    _agree(_state(fs[0]), _state(fs[1]), 199, "atsukf")


# ---- selection ---------------------------------------------------------------------------------------
def test_the_compiled_core_is_the_default_when_built():
    _need_extension()
    for name in NAMES:
        f = make_filter(name, QUAD, MAVLINK12, FilterConfig(r=(1e-6,) * 12), np.zeros(12))
        assert f.core == "compiled" and f._core is not None


def test_environment_and_keyword_choose_the_core(monkeypatch):
    _need_extension()
    cfg = FilterConfig()
    monkeypatch.setenv(compiled.ENV, "numpy")
    assert make_filter("atsukf", QUAD, PAPER6, cfg, np.zeros(12)).core == "numpy"
    assert make_filter("atsukf", QUAD, PAPER6, cfg, np.zeros(12), core="compiled").core == "compiled"
    monkeypatch.setenv(compiled.ENV, "compiled")
    assert make_filter("aukf", QUAD, PAPER6, cfg, np.zeros(12)).core == "compiled"
    monkeypatch.setenv(compiled.ENV, "fortran")
    with pytest.raises(ConfigError, match=compiled.ENV):
        make_filter("atsukf", QUAD, PAPER6, cfg, np.zeros(12))


def test_without_the_extension_the_numpy_reference_runs(monkeypatch):
    monkeypatch.setattr(compiled, "_core", None)
    f = make_filter("atsukf", QUAD, PAPER6, FilterConfig(), np.zeros(12))
    assert f.core == "numpy" and f._core is None
    f.step(np.full(4, 0.3), 0.01, np.zeros(6))
    with pytest.raises(ConfigError, match="not built"):
        make_filter("atsukf", QUAD, PAPER6, FilterConfig(), np.zeros(12), core="compiled")


def test_a_measurement_model_the_core_does_not_know_runs_in_numpy():
    own = Measurement("own6", 6, slice(3, 6), PAPER6.h)
    assert make_filter("tsukf", QUAD, own, FilterConfig(), np.zeros(12)).core == "numpy"
    with pytest.raises(ConfigError, match="own6"):
        make_filter("tsukf", QUAD, own, FilterConfig(), np.zeros(12), core="compiled")


# ---- startup -----------------------------------------------------------------------------------------
def test_the_hot_path_imports_no_scipy():
    """Importing the filters and running the default filter (no divergence) loads no scipy module."""
    code = (
        "import sys, numpy as np\n"
        "from mavhealth.filters import FilterConfig, make_filter\n"
        "from mavhealth.model import PAPER6, ModelParams\n"
        "from mavhealth.vehicle import load_profile\n"
        "m = ModelParams.from_profile(load_profile('sitl-quad'))\n"
        "f = make_filter('atsukf', m, PAPER6, FilterConfig(), np.zeros(12))\n"
        "for _ in range(50):\n"
        "    f.step(np.full(4, 0.25), 0.01, np.zeros(6))\n"
        "print(f.core, sorted(k for k in sys.modules if k.split('.')[0] == 'scipy'))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    core, mods = out.split(" ", 1)
    assert mods.strip() == "[]", mods
    assert core == ("compiled" if compiled.available() else "numpy")


@pytest.mark.parametrize("p", [1e-4, 1e-3, 0.05, 0.5, 1e-9])
def test_chi2_quantiles_match_scipy(p):
    from scipy.stats import chi2

    ks = np.arange(1, 301)
    ours = np.array([chi2_isf(p, int(k)) for k in ks])
    np.testing.assert_allclose(ours, chi2.isf(p, ks), rtol=1e-12)
    if p >= 1e-4:  # what the gate used before; 1 − p rounds p itself by ~1e-16 / p
        np.testing.assert_allclose(ours, chi2.ppf(1.0 - p, ks), rtol=1e-11)
    with pytest.raises(ValueError):
        chi2_isf(0.0, 3)
