"""SMC and PD joint controllers: NumPy reference, limits, anti-windup, reaching law, and the
SMC-vs-PD tracking comparison in native MuJoCo."""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jp
import mujoco
import numpy as np
import pytest

from eval import joint_tracking as jt
from vkhex import constants as C
from vkhex.robot import control

J = C.NUM_JOINTS
DT = 0.002
TAU_MAX = 2.697


def np_smc(p: dict, st: dict, q_des, qd_des, q, qd, tau_max, dt, use_edd, edd_tau):
    """Plain NumPy float64 transcription of eqs. 7-9 + servo loop + anti-windup."""
    e, ed = q_des - q, qd_des - qd
    a = dt / (edd_tau + dt)
    edd = st["edd"] + a * (np.where(st["primed"] > 0, (ed - st["prev_ed"]) / dt, 0.0) - st["edd"])
    r = p["lam"] * np.tanh(p["lam"] * e)

    def tau_of(integral):
        s = p["k_p"] * e + p["k_i"] * integral + p["k_d"] * ed
        sat = np.clip(s / p["phi"], -1, 1)
        extra = p["k_d"] * edd if use_edd else 0.0
        v = (p["eta1"] * sat + p["eta2"] * s + p["k_i"] * r + extra) / p["k_p"] + qd_des
        return p["k_v"] * (v - qd)

    trial = np.clip(st["integral"] + r * dt, -p["integral_limit"], p["integral_limit"])
    tt = tau_of(trial)
    winding = (np.abs(tt) > tau_max) & (np.sign(r) == np.sign(tt))
    integral = np.where(winding, st["integral"], trial)
    return np.clip(tau_of(integral), -tau_max, tau_max), integral, edd


def np_params(params) -> dict:
    """The per-joint gain arrays of a params dataclass."""
    return {
        f.name: np.asarray(getattr(params, f.name), np.float64)
        for f in dataclasses.fields(params)
        if isinstance(getattr(params, f.name), np.ndarray)
    }


@pytest.fixture(scope="module")
def cfg():
    return control.default_config()


@pytest.fixture(scope="module", params=[False, True], ids=["no_edd", "edd"])
def smc(request, cfg):
    c = cfg.smc.copy_and_resolve_references()
    c.use_edd = request.param
    params = control.SMCParams.from_config(c)
    return params, jax.jit(functools.partial(control.smc_torque, params))


@pytest.fixture(scope="module")
def pd(cfg):
    params = control.PDParams.from_config(cfg.pd)
    return params, jax.jit(functools.partial(control.pd_torque, params))


def random_inputs(rng, batch, err_scale=0.05):
    q = rng.uniform(-1, 1, (batch, J))
    return dict(
        q_des=q + err_scale * rng.standard_normal((batch, J)),
        qd_des=rng.standard_normal((batch, J)),
        q=q,
        qd=rng.standard_normal((batch, J)),
        tau_max=TAU_MAX * rng.uniform(0.8, 1.2, (batch, J)),
    )


def test_expand_joint_types_is_leg_major():
    x = np.asarray(control.expand_joint_types((1.0, 2.0, 3.0)))
    assert x.shape == (J,)
    for n, name in enumerate(C.JOINT_NAMES):
        assert x[n] == {"hip": 1.0, "knee": 2.0, "ankle": 3.0}[name.split("_")[1]]
    with pytest.raises(ValueError):
        control.expand_joint_types((1.0, 2.0))


def test_smc_matches_numpy(smc):
    params, fn = smc
    rng = np.random.default_rng(0)
    inp = random_inputs(rng, 16)
    st = dict(
        integral=rng.uniform(-0.1, 0.1, (16, J)),
        prev_ed=rng.standard_normal((16, J)),
        edd=rng.standard_normal((16, J)),
        primed=(rng.uniform(size=(16, J)) > 0.3).astype(np.float64),
    )
    state = control.SMCState(**{k: jp.asarray(v, jp.float32) for k, v in st.items()})
    args = {k: jp.asarray(v, jp.float32) for k, v in inp.items()}
    tau, new = fn(state, **args, dt=DT)
    ref_tau, ref_int, ref_edd = np_smc(
        np_params(params), st, **inp, dt=DT, use_edd=params.use_edd,
        edd_tau=params.edd_filter_tau,
    )  # fmt: skip
    np.testing.assert_allclose(tau, ref_tau, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(new.integral, ref_int, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(new.edd, ref_edd, rtol=1e-4, atol=1e-2)
    np.testing.assert_allclose(new.prev_ed, inp["qd_des"] - inp["qd"], atol=1e-5)
    assert np.all(np.asarray(new.primed) == 1.0)
    # Some joints must saturate and some not, or the clip / windup paths went untested.
    sat = np.isclose(np.abs(ref_tau), inp["tau_max"])
    assert 0 < sat.sum() < sat.size
    # The same function on float64 NumPy is the reference to rounding.
    tau64, new64 = control.smc_torque(params, control.SMCState(**st), **inp, dt=DT)
    assert isinstance(tau64, np.ndarray) and tau64.dtype == np.float64
    np.testing.assert_allclose(tau64, ref_tau, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(new64.integral, ref_int, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(new64.edd, ref_edd, rtol=1e-12, atol=1e-9)


def test_smc_vmap_matches_batch(smc):
    params, fn = smc
    inp = {
        k: jp.asarray(v, jp.float32) for k, v in random_inputs(np.random.default_rng(1), 4).items()
    }
    state = control.smc_init(J, jp)
    vm = jax.jit(
        jax.vmap(functools.partial(control.smc_torque, params), in_axes=(None, 0, 0, 0, 0, 0, None))
    )
    tau_v, _ = vm(state, *inp.values(), DT)
    for b in range(4):
        tau_b, _ = fn(state, *(v[b] for v in inp.values()), DT)
        np.testing.assert_allclose(tau_v[b], tau_b, rtol=1e-6, atol=1e-6)


def test_pd_matches_numpy(pd):
    params, fn = pd
    inp = random_inputs(np.random.default_rng(2), 16)
    tau = fn(**{k: jp.asarray(v, jp.float32) for k, v in inp.items()})
    p = np_params(params)
    ref = p["k_p"] * (inp["q_des"] - inp["q"]) + p["k_d"] * (inp["qd_des"] - inp["qd"])
    ref = np.clip(ref, -inp["tau_max"], inp["tau_max"])
    np.testing.assert_allclose(tau, ref, atol=1e-4)
    np.testing.assert_allclose(control.pd_torque(params, **inp), ref, rtol=1e-13, atol=1e-12)


def test_torques_within_per_joint_limit(smc, pd):
    rng = np.random.default_rng(3)
    inp = {k: jp.asarray(v, jp.float32) for k, v in random_inputs(rng, 64, err_scale=2.0).items()}
    tau_s, _ = smc[1](control.smc_init(J, jp), **inp, dt=DT)
    tau_p = pd[1](**inp)
    for tau in (np.asarray(tau_s), np.asarray(tau_p)):
        assert np.all(np.abs(tau) <= np.asarray(inp["tau_max"]) + 1e-6)
        assert np.mean(np.isclose(np.abs(tau), inp["tau_max"])) > 0.5


def run_const(params, fn, e, steps, tau_max):
    """Holds a constant error e (q̇ = q̇_des = 0) for `steps` controller steps."""
    state = control.smc_init(J, jp)
    q_des = jp.full((J,), e, jp.float32)
    z = jp.zeros((J,), jp.float32)
    for _ in range(steps):
        tau, state = fn(state, q_des, z, z, z, jp.full((J,), tau_max), DT)
    return np.asarray(tau), state


def test_anti_windup(smc):
    params, fn = smc
    # Saturated with the error: the integral must not store what the servo cannot deliver.
    tau, st = run_const(params, fn, 1.0, 50, TAU_MAX)
    np.testing.assert_allclose(tau, TAU_MAX, rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(st.integral), 0.0)
    # Unsaturated: it integrates ρ(λe) dt ...
    e = 1e-4
    tau, st = run_const(params, fn, e, 50, 1e6)
    rho = np.asarray(params.lam) * np.tanh(np.asarray(params.lam) * e)
    np.testing.assert_allclose(st.integral, 50 * rho * DT, rtol=1e-3)
    # ... up to the clamp.
    _, st = run_const(params, fn, 1.0, 500, 1e6)
    np.testing.assert_allclose(st.integral, params.integral_limit, rtol=1e-6)


def test_tracks_on_rigid_joint(cfg):
    """Plant I q̈ = τ (a bare joint, I in kg·m²), unsaturated: the SMC must pull a 0.3 rad
    initial error in and track a 1 Hz sinusoid; fails on any sign error in eqs. 8-9."""
    params = control.SMCParams.from_config(cfg.smc)
    fn = jax.jit(functools.partial(control.smc_torque, params))
    inertia = 0.02
    rng = np.random.default_rng(4)
    q = jp.asarray(rng.uniform(-0.3, 0.3, J), jp.float32)
    qd = jp.zeros((J,), jp.float32)
    state = control.smc_init(J, jp)
    big = jp.full((J,), 1e6, jp.float32)
    errs = []
    for k in range(1000):
        t = k * DT
        q_des = jp.full((J,), 0.2 * np.sin(2 * np.pi * t), jp.float32)
        qd_des = jp.full((J,), 0.4 * np.pi * np.cos(2 * np.pi * t), jp.float32)
        tau, state = fn(state, q_des, qd_des, q, qd, big, DT)
        qd = qd + tau / inertia * DT
        q = q + qd * DT
        errs.append(np.abs(np.asarray(q_des - q)).max())
    assert errs[0] > 0.05
    assert max(errs[-250:]) < 5e-3


def test_integral_removes_static_sag(cfg, pd):
    """Plant I q̈ = τ - 0.5 N·m (a gravity-like load) held at a fixed target: the SMC's
    integral drives the error to ~0 where PD keeps load / k_p."""
    params = control.SMCParams.from_config(cfg.smc)
    fn = jax.jit(functools.partial(control.smc_torque, params))
    load, inertia = 0.5, 0.02
    lim = jp.full((J,), TAU_MAX, jp.float32)
    z = jp.zeros((J,), jp.float32)
    final = {}
    for name in ("smc", "pd"):
        q, qd, state = z, z, control.smc_init(J, jp)
        for _ in range(1500):
            if name == "smc":
                tau, state = fn(state, z, z, q, qd, lim, DT)
            else:
                tau = pd[1](z, z, q, qd, lim)
            qd = qd + (tau - load) / inertia * DT
            q = q + qd * DT
        final[name] = np.abs(np.asarray(q)).max()
    np.testing.assert_allclose(final["pd"], load / cfg.pd.k_p[0], rtol=1e-2)
    assert final["smc"] < 0.05 * final["pd"]


# --- MuJoCo: geometry helpers and the SMC-vs-PD comparison ------------------------------


def test_leg_geometry_matches_mujoco():
    model = jt.floor_model()
    data = mujoco.MjData(model)
    geo, idx = jt.leg_geometry(model), jt.indices(model)
    q = np.random.default_rng(5).uniform(-1, 1, (C.NUM_LEGS, 3))
    data.qpos[idx.qpos] = q.reshape(-1)
    mujoco.mj_kinematics(model, data)
    torso = data.body(C.ROOT_BODY).xpos
    sites = np.array([data.site(s).xpos for s in C.FOOT_SITES]) - torso
    np.testing.assert_allclose(jt.leg_fk(geo, q), sites, atol=1e-9)
    stance = np.tile(jt.nominal_stance(), (C.NUM_LEGS, 1))
    np.testing.assert_allclose(jt.leg_ik(geo, jt.leg_fk(geo, stance)), stance, atol=1e-9)
    assert 0.29 < jt.stance_height(geo, jt.nominal_stance()) < 0.31


@pytest.fixture(scope="module")
def scenarios():
    return jt.scenarios()


@pytest.fixture(scope="module")
def tracking(scenarios, cfg):
    """RMS errors (rad) on both scenarios with Table 4 sensor noise; PD at its default
    (grid-best) gains and at neighbours of them."""
    smc_p = control.SMCParams.from_config(cfg.smc)
    pd_gains = {"default": (cfg.pd.k_p[0], cfg.pd.k_d[0]), "half_kp": (240.0, 4.0),
                "double_kp": (960.0, 4.0), "half_kd": (480.0, 2.0)}  # fmt: skip
    out = {}
    for name, scn in scenarios.items():
        r = jt.run(scn, jt.make_smc(smc_p), noise=jt.TABLE4_NOISE)
        out[name] = {"smc": r.rms(scn.t_measure), "smc_tau_cmd": np.abs(r.tau_cmd).max()}
        for label, (kp, kd) in pd_gains.items():
            if name == "air" and label != "default":
                continue
            rp = jt.run(scn, jt.make_pd(jt.pd_params(kp, kd)), noise=jt.TABLE4_NOISE)
            out[name][f"pd_{label}"] = rp.rms(scn.t_measure)
            out[name][f"pd_{label}_tau_cmd"] = np.abs(rp.tau_cmd).max()
    return out


def test_smc_beats_pd_on_loaded_stance(tracking):
    res = tracking["floor"]
    pds = {k: v for k, v in res.items() if k.startswith("pd_") and not k.endswith("tau_cmd")}
    assert len(pds) == 4
    for name, rms in pds.items():
        assert res["smc"] < 0.75 * rms, (name, np.rad2deg(res["smc"]), np.rad2deg(rms))
    assert np.rad2deg(res["smc"]) < 0.1


def test_smc_beats_default_pd_in_air(tracking):
    res = tracking["air"]
    assert res["smc"] < res["pd_default"]


def test_commanded_torques_within_limit(tracking):
    for res in tracking.values():
        for k, v in res.items():
            if k.endswith("tau_cmd"):
                assert v <= TAU_MAX + 1e-6, k
