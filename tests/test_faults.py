"""Faults on the robot path: every runtime stage over wide inputs, and what the runtime
(vkhex.deploy: Controller, NumpyPolicy, OnnxPolicy) does with non-finite and implausible ones.

Two halves:

* The stages of ``vkhex.robot`` (gait command and step, foot trajectories, IK, SMC / PD,
  observation build): property tests that finite inputs of any size, well beyond what the
  robot can reach, give finite outputs within their ranges. The runtime relies on this: it
  only has to keep non-finite and implausible values out (``vkhex.deploy.faults``).
* The runtime: whatever the readings, actions and policy outputs (NaN, +-inf, huge), every
  torque is finite and within +-tau_max, the controller state stays finite, each bad value
  is counted per kind, and the run equals one in which the bad values had been replaced by
  the held ones (their last good values), so it recovers on the next clean tick.

No MJX compile: the stages run on NumPy; the policies come from a small bundle made here.
"""

from __future__ import annotations

import dataclasses
import json
import math

import mujoco
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vkhex import constants, deploy, layout
from vkhex.deploy import controller as controller_module
from vkhex.deploy import faults
from vkhex.learn import export
from vkhex.robot import control, gait, hierarchy, kinematics, mjcf, observation, trajectory
from vkhex.sim import env as vkenv

J = constants.NUM_JOINTS
SETTINGS = settings(max_examples=40, deadline=None, derandomize=True, database=None)
FINITE = st.floats(allow_nan=False, allow_infinity=False)
NON_FINITE = st.sampled_from([math.nan, math.inf, -math.inf])
# What a bad reading can be: not finite, or finite of any size (held when implausible).
ANY = st.one_of(NON_FINITE, FINITE, st.sampled_from([1e300, -1e300, 1e9, -50.0]))
MJ_MODEL = mujoco.MjModel.from_xml_path(str(constants.SCENE_XML))
GEOMETRY = mjcf.leg_geometry(MJ_MODEL)
TAU_MAX = np.asarray(MJ_MODEL.actuator_ctrlrange[:, 1], np.float64)
DT = float(MJ_MODEL.opt.timestep)
CONFIGS = {"default": vkenv.default_config().to_dict()}
_prior = vkenv.default_config()
_prior.gait.step_residual = 0.05
_prior.gait.offset_prior = "tripod"
_prior.gait.offset_basis = "legs"
CONFIGS["prior"] = _prior.to_dict()
_live = vkenv.default_config()
_live.gait.live_support_speed = True
_live.gait.latch = "mean"
CONFIGS["live_mean"] = _live.to_dict()
_pd = vkenv.default_config()
_pd.controller = "pd"
CONFIGS["pd"] = _pd.to_dict()
# The bundle's observation: the default env's layout (the paper's 17 + the planner state).
OBS_LAYOUT = layout.obs_layout_for(CONFIGS["default"])
OBS_SIZE = layout.size(OBS_LAYOUT)


def vectors(n: int, elements: st.SearchStrategy = FINITE) -> st.SearchStrategy:
    return st.lists(elements, min_size=n, max_size=n).map(lambda x: np.asarray(x, np.float64))


def _finite_tree(tree) -> bool:
    return all(np.all(np.isfinite(np.asarray(x, np.float64))) for x in tree)


# ---------------------------------------------------------------------------- the stages
def _hierarchy(variant: str = "default") -> hierarchy.Hierarchy:
    return hierarchy.Hierarchy.from_config(CONFIGS[variant], GEOMETRY, DT, np)


@pytest.mark.filterwarnings("ignore:overflow:RuntimeWarning")
@pytest.mark.parametrize("variant", ["default", "prior", "live_mean"])
def test_gait_command_and_step_stay_finite_and_in_range(variant):
    """Any finite actions and target velocities (up to the largest float), held for any
    number of substeps: every planner state field stays finite, clocks and offsets in
    [0, 1), duties in [duty_min, duty_max], every latched xy within step_length_max / 2."""
    h = _hierarchy(variant)
    p = h.gait

    @SETTINGS
    @given(
        st.lists(
            st.tuples(vectors(layout.ACTION_SIZE), vectors(3), st.integers(1, 40)),
            min_size=1,
            max_size=12,
        )
    )
    def run(segments):
        state, _ = hierarchy.start(
            h, hierarchy.command(h, np.zeros(layout.ACTION_SIZE), np.zeros(3))
        )
        reach = 0.5 * p.step_length_max * (1 + 1e-9)
        for action, target, n in segments:
            cmd = hierarchy.command(h, action, target)
            assert p.duty_min <= cmd.duty <= p.duty_max and np.all(np.isfinite(cmd.offsets))
            for _ in range(n):
                state = gait.step(state, cmd, p, h.dt)
            assert _finite_tree(state), state
            assert np.all((state.clock >= 0) & (state.clock < 1))
            assert np.all((state.offsets >= 0) & (state.offsets < 1)) and state.offsets[0] == 0
            assert np.all((state.duty >= p.duty_min) & (state.duty <= p.duty_max))
            for xy in (state.touchdown, state.liftoff, state.support):
                assert np.all(np.linalg.norm(xy, axis=-1) <= reach)

    run()


@pytest.mark.filterwarnings("ignore:overflow:RuntimeWarning")
@SETTINGS
@given(
    st.floats(0.0, 2.0, exclude_max=True),
    vectors(2, st.floats(-1e100, 1e100)),
    vectors(2, st.floats(-1e100, 1e100)),
    vectors(2, st.floats(-1e100, 1e100)),
    st.floats(-1e3, 1e3),
)
def test_foot_trajectory_is_finite_and_bounded(phi, liftoff, touchdown, support, rate):
    """Any phase and any (finite, however far) latched points: the target lies between
    lift-off and touch-down in swing (at the support point in support), its height within
    [-delta (1 + eta), step_height]; its velocity is finite."""
    tp = trajectory.TrajectoryParams.from_config(CONFIGS["default"]["trajectory"])
    off = trajectory.foot_offset(np.asarray(phi), liftoff, touchdown, support, tp)
    vel = trajectory.foot_velocity(
        np.asarray(phi), np.asarray(rate), liftoff, touchdown, support, tp
    )
    assert np.all(np.isfinite(off)) and np.all(np.isfinite(vel))
    assert -tp.delta * (1 + tp.eta) - 1e-12 <= off[2] <= tp.step_height + 1e-12
    if phi < 1.0:
        lo, hi = np.minimum(liftoff, touchdown), np.maximum(liftoff, touchdown)
        slack = 1e-12 * np.maximum(np.abs(lo), np.abs(hi)) + 1e-300
        assert np.all((off[:2] >= lo - slack) & (off[:2] <= hi + slack))
    else:
        np.testing.assert_array_equal(off[:2], support)


@pytest.mark.filterwarnings("ignore:overflow:RuntimeWarning")
@SETTINGS
@given(st.lists(vectors(3, st.floats(-1e300, 1e300)), min_size=6, max_size=6))
def test_ik_is_finite_and_within_joint_limits_for_any_target(feet):
    """Any torso-frame foot targets up to 1e300 m: joint angles finite and within limits."""
    q = kinematics.ik_body(np.stack(feet), GEOMETRY)
    assert q.shape == (J,) and np.all(np.isfinite(q))
    legs = q.reshape(constants.NUM_LEGS, 3)
    assert np.all((legs >= GEOMETRY.q_min) & (legs <= GEOMETRY.q_max))


def _plausible_joint_inputs():
    """q_des within the joint limits, qd_des up to the joint range per substep."""
    q_min, q_max = np.tile(GEOMETRY.q_min, 6), np.tile(GEOMETRY.q_max, 6)
    qd_des_max = float(np.max(q_max - q_min)) / DT
    unit = vectors(J, st.floats(0.0, 1.0))
    q_des = unit.map(lambda u: q_min + u * (q_max - q_min))
    qd_des = vectors(J, st.floats(-qd_des_max, qd_des_max))
    return q_des, qd_des


@pytest.mark.filterwarnings("ignore:overflow:RuntimeWarning")
@SETTINGS
@given(*_plausible_joint_inputs(), vectors(J), vectors(J), vectors(J, st.floats(-1.0, 1.0)))
def test_smc_torque_is_finite_and_limited_for_any_measurement(q_des, qd_des, q, qd, integral):
    """Targets as the IK gives them, measurements q, qd of any finite size: the torque is
    finite and within +-tau_max and the integral stays within its limit."""
    params = control.SMCParams.from_config(CONFIGS["default"]["control"]["smc"])
    state = control.smc_init(J, np)._replace(integral=integral * params.integral_limit)
    tau, new = control.smc_torque(params, state, q_des, qd_des, q, qd, TAU_MAX, DT)
    assert np.all(np.isfinite(tau)) and np.all(np.abs(tau) <= TAU_MAX)
    assert np.all(np.abs(new.integral) <= params.integral_limit)


@pytest.mark.parametrize("controller", ["smc", "smc_edd", "pd"])
def test_joint_controllers_stay_finite_over_plausible_readings(controller):
    """Readings within the runtime's SensorLimits, many substeps: torques finite and within
    +-tau_max, every SMC state field finite (ë's filter included, also with use_edd)."""
    lim = faults.SensorLimits()
    q_lo = np.tile(GEOMETRY.q_min, 6) - lim.q_margin
    q_hi = np.tile(GEOMETRY.q_max, 6) + lim.q_margin
    smc_cfg = dict(CONFIGS["default"]["control"]["smc"], use_edd=controller == "smc_edd")
    smc = control.SMCParams.from_config(smc_cfg)
    pd = control.PDParams.from_config(CONFIGS["default"]["control"]["pd"])
    q_des_s, qd_des_s = _plausible_joint_inputs()
    unit = vectors(J, st.floats(0.0, 1.0))
    step = st.tuples(q_des_s, qd_des_s, unit, vectors(J, st.floats(-lim.qd_max, lim.qd_max)))

    @SETTINGS
    @given(st.lists(step, min_size=1, max_size=20))
    def run(steps):
        state = control.smc_init(J, np)
        for q_des, qd_des, u, qd in steps:
            q = q_lo + u * (q_hi - q_lo)
            if controller == "pd":
                tau = control.pd_torque(pd, q_des, qd_des, q, qd, TAU_MAX)
            else:
                tau, state = control.smc_torque(smc, state, q_des, qd_des, q, qd, TAU_MAX, DT)
            assert np.all(np.isfinite(tau)) and np.all(np.abs(tau) <= TAU_MAX)
            assert _finite_tree(state)

    run()


@SETTINGS
@given(vectors(3, ANY), vectors(3, ANY), ANY, vectors(layout.ACTION_SIZE, ANY), vectors(3, ANY))
def test_observation_build_places_every_value_and_spreads_nothing(linvel, angvel, h, act, tv):
    """The builder is a pure concatenation in the layout's order: a non-finite part stays
    in its own slice (so the runtime must check the parts, as it does, before the policy)."""
    parts = {
        "base_linvel": linvel,
        "base_angvel": angvel,
        "base_height": h,
        "last_action": act,
        "target_vel": tv,
    }
    obs = observation.build(parts)
    want = np.concatenate([np.reshape(parts[name], (-1,)) for name, _ in layout.OBS_LAYOUT])
    np.testing.assert_array_equal(obs, want)


# ---------------------------------------------------------------------------- the runtime
def _bundle_arrays(seed: int = 0, weight_scale: float = 1.0, nan: bool = False) -> dict:
    """A deploy bundle's arrays (vkhex.deploy.policy's format) with a random SAC-shaped MLP."""
    rng = np.random.default_rng(seed)
    sizes = (OBS_SIZE, 32, 32, 2 * layout.ACTION_SIZE)
    arrays = {
        "num_layers": np.asarray(len(sizes) - 1),
        "hidden_activation": np.asarray("relu"),
        "obs_mean": (0.3 * rng.standard_normal(OBS_SIZE)).astype(np.float32),
        "obs_std": rng.uniform(0.2, 2.0, OBS_SIZE).astype(np.float32),
        "action_size": np.asarray(layout.ACTION_SIZE),
        "obs_layout": np.asarray(json.dumps(OBS_LAYOUT)),
        "action_layout": np.asarray(json.dumps(layout.ACTION_LAYOUT)),
        "env_config": np.asarray(json.dumps(CONFIGS["default"])),
        "geometry": np.asarray(json.dumps(GEOMETRY.to_dict())),
        "tau_max": TAU_MAX,
        "physics_dt": np.asarray(DT),
        "algorithm": np.asarray("sac"),
        "source": np.asarray(json.dumps({"run_dir": "tests", "step": 0})),
    }
    for i, (n_in, n_out) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
        w = weight_scale * rng.standard_normal((n_in, n_out)) / np.sqrt(n_in)
        arrays[f"layer_{i}_weight"] = w.astype(np.float32)
        arrays[f"layer_{i}_bias"] = (0.1 * rng.standard_normal(n_out)).astype(np.float32)
    if nan:
        arrays["layer_1_bias"][3] = np.nan
    return arrays


@pytest.fixture(scope="module")
def bundles(tmp_path_factory):
    """{name: (Bundle, onnx path)}: a plain random policy and one with a NaN weight."""
    out = {}
    for name, kw in (("good", {}), ("nan", {"nan": True})):
        arrays = _bundle_arrays(**kw)
        path = tmp_path_factory.mktemp("faults") / f"{name}.npz"
        export.write_npz(arrays, path)
        onnx_path = export.write_onnx(arrays, path.with_suffix(".onnx"))
        out[name] = (deploy.load_bundle(path), onnx_path)
    return out


def _policy(bundles, kind: str, name: str = "good"):
    bundle, onnx_path = bundles[name]
    return deploy.NumpyPolicy(bundle) if kind == "numpy" else deploy.OnnxPolicy(onnx_path)


def _controller(policy=None, variant: str = "default") -> deploy.Controller:
    return deploy.Controller(CONFIGS[variant], GEOMETRY, policy, TAU_MAX, DT)


TARGET = np.array([0.3, 0.0, 0.0])
_LIM = faults.SensorLimits()
BOUNDS = {  # (lo, hi) of each Sensors field, written out here from SensorLimits
    "base_linvel": (-_LIM.linvel_max, _LIM.linvel_max),
    "base_angvel": (-_LIM.angvel_max, _LIM.angvel_max),
    "base_height": (_LIM.height_min, _LIM.height_max),
    "target_vel": (-_LIM.target_vel_max, _LIM.target_vel_max),
    "q": (np.tile(GEOMETRY.q_min, 6) - _LIM.q_margin, np.tile(GEOMETRY.q_max, 6) + _LIM.q_margin),
    "qd": (-_LIM.qd_max, _LIM.qd_max),
}
FIELDS = tuple(BOUNDS)


def _clean_readings(ctrl: deploy.Controller, n: int, seed: int) -> list[dict[str, np.ndarray]]:
    """n plausible readings, as {Sensors field: value} (base_height a [] array)."""
    rng = np.random.default_rng(seed)
    q0 = ctrl.q_des
    return [
        {
            "base_linvel": TARGET + 0.05 * rng.standard_normal(3),
            "base_angvel": 0.1 * rng.standard_normal(3),
            "base_height": np.asarray(ctrl.stance_height + 0.01 * rng.standard_normal()),
            "q": q0 + 0.05 * rng.standard_normal(J),
            "qd": 0.5 * rng.standard_normal(J),
            "target_vel": TARGET,
        }
        for _ in range(n)
    ]


def _defaults(ctrl: deploy.Controller) -> dict[str, np.ndarray]:
    """What is held before any good value (docs/deploy.md)."""
    return {
        "base_linvel": np.zeros(3),
        "base_angvel": np.zeros(3),
        "base_height": np.asarray(ctrl.stance_height),
        "q": ctrl.q_des.copy(),
        "qd": np.zeros(J),
        "target_vel": TARGET,  # reset(TARGET)
    }


def _held(readings, defaults, fields=FIELDS):
    """The readings with each bad element replaced by that element's last good value, and
    how many readings of each field had a bad element."""
    good = {k: np.asarray(v, np.float64).copy() for k, v in defaults.items()}
    out, bad_counts = [], dict.fromkeys(fields, 0)
    for r in readings:
        clean = dict(r)
        for k in fields:
            lo, hi = BOUNDS[k]
            x = np.asarray(r[k], np.float64)
            ok = (x >= lo) & (x <= hi)
            bad_counts[k] += int(not np.all(ok))
            good[k] = np.where(ok, x, good[k])
            clean[k] = good[k].copy()
        out.append(clean)
    return out, bad_counts


def _sensors(r: dict) -> deploy.Sensors:
    return deploy.Sensors(**{k: r[k] for k in FIELDS})


def _inject(readings, hits):
    """A copy of readings with hits = [(reading index, field, element, value)] applied."""
    out = [{k: np.array(v, np.float64) for k, v in r.items()} for r in readings]
    for i, field, j, value in hits:
        x = out[i % len(out)][field]
        if x.ndim == 0:
            out[i % len(out)][field] = np.asarray(value)
        else:
            x[j % x.size] = value
    return out


def _hits(fields, n_readings: int):
    return st.lists(
        st.tuples(st.integers(0, n_readings - 1), st.sampled_from(fields), st.integers(0, J), ANY),
        max_size=12,
    )


def _assert_safe(tau, ctrl):
    assert np.all(np.isfinite(tau)) and np.all(np.abs(tau) <= ctrl.tau_max)
    assert _finite_tree(ctrl.gait_state) and _finite_tree(ctrl.smc_state)
    assert np.all(np.isfinite(ctrl.q_des)) and np.all(np.isfinite(ctrl.last_action))


N_SUBSTEPS = 30


@pytest.mark.parametrize("variant", ["default", "pd"])
def test_substeps_hold_bad_joint_readings_and_equal_the_held_run(variant):
    """Substeps on readings with any mix of NaN, +-inf and huge elements in q and qd: every
    torque finite and within +-tau_max, the state finite, the number of bad readings counted
    per kind, and torques equal to a run on the held values (which counts nothing)."""

    @SETTINGS
    @given(_hits(("q", "qd"), N_SUBSTEPS))
    def run(hits):
        a, b = _controller(variant=variant), _controller(variant=variant)
        for c in (a, b):
            c.reset(TARGET)
            c.set_action(gait.rhythmic_action("tripod", 0.3, c.gait_params, np), TARGET)
        clean = _clean_readings(a, N_SUBSTEPS, seed=1)
        raw = _inject(clean, hits)
        held, bad = _held(raw, _defaults(a), ("q", "qd"))
        for r, h in zip(raw, held, strict=True):
            tau = a.substep(r["q"], r["qd"])
            _assert_safe(tau, a)
            np.testing.assert_array_equal(tau, b.substep(h["q"], h["qd"]))
        assert {k: a.faults.counts[k] for k in ("q", "qd")} == bad
        assert not any(b.faults.counts.values())
        last = raw[-1]
        bounds = {k: (last[k] >= BOUNDS[k][0]) & (last[k] <= BOUNDS[k][1]) for k in ("q", "qd")}
        assert a.faults.fault == (not all(ok.all() for ok in bounds.values()))

    run()


N_TICKS = 12


@pytest.mark.parametrize("kind", ["numpy", "onnx"])
def test_ticks_hold_bad_sensor_readings_and_equal_the_held_run(bundles, kind):
    """Ticks (policy, then 5 substeps) on readings with bad elements in any Sensors field:
    torques and actions finite, torques within limits, every bad reading counted once per
    field, and the run equal to one on the held values."""

    @settings(SETTINGS, max_examples=25)
    @given(_hits(FIELDS, N_TICKS))
    def run(hits):
        a, b = _controller(_policy(bundles, kind)), _controller(_policy(bundles, kind))
        a.reset(TARGET), b.reset(TARGET)
        raw = _inject(_clean_readings(a, N_TICKS, seed=2), hits)
        held, bad = _held(raw, _defaults(a))
        for r, h in zip(raw, held, strict=True):
            cmd = a.tick(_sensors(r))
            for tau in cmd.tau:
                _assert_safe(tau, a)
            want = b.tick(_sensors(h))
            np.testing.assert_array_equal(cmd.tau, want.tau)
            np.testing.assert_array_equal(a.last_action, b.last_action)
        assert {k: a.faults.counts[k] for k in FIELDS} == bad
        assert a.faults.counts["action"] == 0 and a.faults.counts["state"] == 0
        assert not any(b.faults.counts.values())

    run()


@pytest.mark.parametrize("field", FIELDS)
def test_one_nan_reading_is_held_and_the_next_clean_tick_recovers(bundles, field):
    """The issue's case: one NaN reading of one field for one tick. Before, the torques were
    NaN on that tick and every later one until reset(). Now that tick runs on the held value
    (the element's last good reading), so every torque equals a run whose reading of that
    element at that tick was the previous one; the fault is flagged on that tick only and
    counted once."""
    ticks = 20
    a = _controller(_policy(bundles, "numpy"))
    b = _controller(_policy(bundles, "numpy"))
    a.reset(TARGET), b.reset(TARGET)
    clean = _clean_readings(a, ticks, seed=3)
    raw = _inject(clean, [(8, field, 4, math.nan)])
    held = [dict(r) for r in clean]  # element 4 of the field keeps its reading of tick 7
    held[8] = _inject(clean, [(8, field, 4, np.ravel(clean[7][field])[4 % clean[7][field].size])])[
        8
    ]
    for t, (r, h) in enumerate(zip(raw, held, strict=True)):
        cmd = a.tick(_sensors(r))
        assert np.all(np.isfinite(cmd.tau)), f"tick {t}"
        np.testing.assert_array_equal(cmd.tau, b.tick(_sensors(h)).tau)
        assert a.faults.fault == (t == 8) and a.faults.active[field] == (t == 8)
        if t == 8:
            assert a.faults.status()["active"] == [field] and a.faults.stale_s > 0
    assert a.faults.counts[field] == 1 and sum(a.faults.counts.values()) == 1
    assert a.faults.consecutive[field] == 0 and a.faults.stale_s == 0.0


def test_joint_reading_held_for_a_while_is_stale_for_the_watchdog():
    """Ten substeps of NaN q: consecutive counts them, stale_s says how long (10 x 2 ms),
    and the first good reading clears both; counts stay, across reset() too."""
    ctrl = _controller()
    ctrl.reset(TARGET)
    r = _clean_readings(ctrl, 1, seed=4)[0]
    for i in range(10):
        ctrl.substep(np.full(J, np.nan), r["qd"])
        assert ctrl.faults.consecutive["q"] == i + 1
    assert ctrl.faults.fault and ctrl.faults.stale_s == pytest.approx(10 * DT)
    ctrl.substep(r["q"], r["qd"])
    assert not ctrl.faults.fault and ctrl.faults.stale_s == 0.0 and ctrl.faults.counts["q"] == 10
    ctrl.substep(np.full(J, np.nan), r["qd"])
    ctrl.reset(TARGET)
    assert not ctrl.faults.fault and ctrl.faults.counts["q"] == 11
    status = ctrl.faults.status()
    assert json.loads(json.dumps(status)) == status


@pytest.mark.filterwarnings("ignore:overflow:RuntimeWarning")
@pytest.mark.parametrize("kind", ["numpy", "onnx"])
def test_policies_never_return_a_non_finite_action(bundles, kind):
    """Observations with NaN, +-inf or huge values, one at a time and in batches: actions
    finite and in [-1, 1]; each non-finite observation row counted as ``obs`` and answered
    with the held action (the last good single action), other rows as without it."""
    policy = _policy(bundles, kind)
    ref = _policy(bundles, kind)
    obs0 = export.random_observations(np.random.default_rng(5), 8, OBS_LAYOUT).astype(np.float64)

    @SETTINGS
    @given(st.lists(st.tuples(st.integers(0, 7), st.integers(0, OBS_SIZE - 1), ANY), max_size=10))
    def run(hits):
        obs = obs0.copy()
        for i, j, v in hits:
            obs[i, j] = v
        dtype = np.float32 if kind == "onnx" else np.float64
        with np.errstate(over="ignore", invalid="ignore"):
            bad_rows = ~np.all(np.isfinite(obs.astype(dtype)), axis=-1)
        held = policy(obs0[0])
        before = dict(policy.faults.counts)
        out = policy(obs)
        assert np.all(np.isfinite(out)) and np.all(np.abs(out) <= 1.0)
        # the network alone on the same batch, bad rows zeroed (what the guard runs)
        with np.errstate(over="ignore", invalid="ignore"):
            raw = ref._forward(np.where(bad_rows[:, None], 0.0, obs).astype(dtype))
        bad_actions = ~np.all(np.isfinite(raw), axis=-1) & ~bad_rows
        want = np.where((bad_rows | bad_actions)[:, None], held, raw)
        np.testing.assert_array_equal(out, want)
        assert policy.faults.counts["obs"] - before["obs"] == int(bad_rows.sum())
        assert policy.faults.counts["action"] - before["action"] == int(bad_actions.sum())
        assert policy.faults.fault == bool(bad_rows.any() or bad_actions.any())
        for row, bad in zip(obs, bad_rows, strict=True):
            single = policy(row)
            assert np.all(np.isfinite(single)) and policy.faults.active["obs"] == bad

    run()


@pytest.mark.parametrize("kind", ["numpy", "onnx"])
def test_a_nan_policy_is_held_by_the_policy_and_the_controller(bundles, kind):
    """A bundle with one NaN weight: the policy answers the held action (zeros: it never had
    a good one) and counts ``action``; the controller keeps its last action, counts
    ``action`` per decision (the policy runs once per decision_ticks ticks), and its
    torques stay finite."""
    policy = _policy(bundles, kind, "nan")
    np.testing.assert_array_equal(policy(np.zeros(OBS_SIZE)), np.zeros(layout.ACTION_SIZE))
    assert policy.faults.counts == {"obs": 0, "action": 1} and policy.faults.fault
    ctrl = _controller(policy)
    ctrl.reset(TARGET)
    initial = ctrl.last_action.copy()
    for t, r in enumerate(_clean_readings(ctrl, 10, seed=6)):
        cmd = ctrl.tick(_sensors(r))
        assert np.all(np.isfinite(cmd.tau)) and np.all(np.abs(cmd.tau) <= TAU_MAX)
        np.testing.assert_array_equal(ctrl.last_action, initial)
        decisions = t // ctrl.decision_ticks + 1
        assert ctrl.faults.counts["action"] == decisions and ctrl.faults.fault


@SETTINGS
@given(st.lists(st.tuples(vectors(layout.ACTION_SIZE, ANY), vectors(3, ANY)), max_size=8))
def test_set_action_holds_a_bad_action_or_command(steps):
    """set_action with NaN / inf / huge values: a non-finite action keeps the last action,
    a bad target velocity its last good value; torques finite and within limits."""
    ctrl = _controller()
    ctrl.reset(TARGET)
    r = _clean_readings(ctrl, 1, seed=7)[0]
    n_bad_action = n_bad_target = 0
    for action, target in steps:
        last_action, last_command = ctrl.last_action.copy(), ctrl.command.copy()
        ctrl.set_action(action, target)
        if np.all(np.isfinite(action)):
            np.testing.assert_array_equal(ctrl.last_action, np.clip(action, -1, 1))
        else:
            n_bad_action += 1
            np.testing.assert_array_equal(ctrl.last_action, last_action)
        ok = (target >= BOUNDS["target_vel"][0]) & (target <= BOUNDS["target_vel"][1])
        n_bad_target += int(not ok.all())
        np.testing.assert_array_equal(ctrl.command, np.where(ok, target, last_command))
        for _ in range(ctrl.n_substeps):
            _assert_safe(ctrl.substep(r["q"], r["qd"]), ctrl)
    assert ctrl.faults.counts["action"] == n_bad_action
    assert ctrl.faults.counts["target_vel"] == n_bad_target


def test_a_non_finite_substep_result_is_not_taken(monkeypatch):
    """The backstop behind the input checks, with the stack made to fail: a substep whose
    torque is NaN is not taken (state kept, the previous torque sent again); a NaN that
    reaches the state without the torque (here the SMC's ë filter) is caught at the next
    whole-state check and the last state that passed is put back. Both count ``state``; the
    next substeps run as if the bad one had not happened."""
    real = hierarchy.substep
    poison = {}

    def substep(*args, **kw):
        out = real(*args, **kw)
        what = poison.pop("what", None)
        if what == "tau":
            return out._replace(tau=np.full(J, np.nan))
        if what == "edd":
            return out._replace(ctrl=out.ctrl._replace(edd=np.full(J, np.nan)))
        return out

    monkeypatch.setattr(controller_module.hierarchy, "substep", substep)
    a, b = _controller(), _controller()
    for c in (a, b):
        c.reset(TARGET)
        c.set_action(gait.rhythmic_action("tripod", 0.3, c.gait_params, np), TARGET)
    r = _clean_readings(a, 1, seed=8)[0]
    for _ in range(3):
        np.testing.assert_array_equal(a.substep(r["q"], r["qd"]), b.substep(r["q"], r["qd"]))
    before, last_tau = a.gait_state, a.last.tau
    poison["what"] = "tau"
    np.testing.assert_array_equal(a.substep(r["q"], r["qd"]), last_tau)
    assert a.gait_state is before and a.faults.counts["state"] == 1 and a.faults.fault
    for _ in range(4):
        np.testing.assert_array_equal(a.substep(r["q"], r["qd"]), b.substep(r["q"], r["qd"]))
        assert not a.faults.fault
    # a whole-state check is due every n_substeps substeps; poison the first after one
    while a.faults._since_check != 0:
        np.testing.assert_array_equal(a.substep(r["q"], r["qd"]), b.substep(r["q"], r["qd"]))
    good = a._state()
    poison["what"] = "edd"
    for _ in range(a.n_substeps):
        tau = a.substep(r["q"], r["qd"])
        b.substep(r["q"], r["qd"])
        assert np.all(np.isfinite(tau))
    assert a.faults.counts["state"] == 2
    assert all(x is y for x, y in zip(a._state(), good, strict=True))
    assert _finite_tree(a.smc_state) and _finite_tree(a.gait_state)


def test_wiring_errors_raise():
    """A wrong-sized reading, a non-finite or non-positive torque limit: ValueError, not a
    fault (a wiring or configuration bug shows at the first tick). Lists and float32 arrays
    are readings like any other."""
    ctrl, twin = _controller(), _controller()
    ctrl.reset(TARGET), twin.reset(TARGET)
    r = _clean_readings(ctrl, 1, seed=10)[0]  # a list takes the general path, float32 is cast
    np.testing.assert_array_equal(
        ctrl.substep(list(r["q"]), r["qd"].astype(np.float32)),
        twin.substep(r["q"], r["qd"].astype(np.float32).astype(np.float64)),
    )
    with pytest.raises(ValueError, match="q: expected 18 values"):
        ctrl.substep(np.zeros(J - 1), np.zeros(J))
    with pytest.raises(ValueError, match="base_linvel"):
        ctrl.faults.sensors(dataclasses.replace(_sensors(_defaults(ctrl)), base_linvel=[0.0]))
    for bad in (np.nan, 0.0, -1.0):
        with pytest.raises(ValueError, match="tau_max"):
            deploy.Controller(CONFIGS["default"], GEOMETRY, None, bad, DT)


def test_from_bundle_takes_other_servos_torque_limit(bundles):
    """docs/deploy.md: pass tau_max= to from_bundle for other servos (it used to raise a
    TypeError: tau_max twice); every torque is then within the new limit."""
    bundle, _ = bundles["good"]
    with pytest.raises(ValueError, match="tau_max"):
        deploy.Controller.from_bundle(bundle, tau_max=np.nan)
    ctrl = deploy.Controller.from_bundle(bundle, tau_max=1.0)
    ctrl.reset(TARGET)
    for r in _clean_readings(ctrl, 5, seed=9):
        tau = ctrl.tick(_sensors(r)).tau
        assert np.all(np.isfinite(tau)) and np.max(np.abs(tau)) == pytest.approx(1.0)
