"""The NumPy deploy runtime against the JAX hierarchy, and its independence from JAX.

Both sides get identical random action sequences (one per 10 ms tick) and random joint
readings (one per 2 ms substep); the JAX side runs exactly the functions the env's
substep runs (gait.step, trajectory.foot_offsets, kinematics.ik_body, control.smc_torque),
jitted. Compared: foot targets, joint targets and torques at every substep.
"""

from __future__ import annotations

import ast
import json
import pathlib
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jp
import mujoco
import numpy as np
import pytest

from vkhex import constants, layout
from vkhex import deploy as dp
from vkhex.deploy import control as dcontrol
from vkhex.deploy import gait as dgait
from vkhex.learn import export
from vkhex.robot import control, gait, kinematics, trajectory
from vkhex.sim import env as vkenv

TICKS = 300  # 1500 substeps (3 s, ~4 gait cycles)
DEPLOY_DIR = pathlib.Path(dp.__file__).parent
FORBIDDEN = ("jax", "jaxlib", "flax", "brax", "mujoco", "optax", "orbax")


@pytest.fixture(scope="module")
def env_cfg():
    # The parity tolerances below were derived on this random-action sample with the
    # first offset mapping (seam 0). The default seam maps the same actions to other
    # gaits, some of which pass near the folded ankle, where the IK amplifies float32
    # rounding (measured: tau max 0.30 N.m, median 5e-4). The seam itself is compared
    # by test_action_mapping_matches_jax.
    cfg = vkenv.default_config()
    cfg.gait.offset_seam = 0.0
    return cfg


@pytest.fixture(scope="module")
def mj_model():
    return mujoco.MjModel.from_xml_path(str(constants.SCENE_XML))


@pytest.fixture(scope="module")
def np_controller(env_cfg, mj_model):
    geom = dp.LegGeometry.from_dict(export.geometry_dict(mj_model))
    tau_max = mj_model.actuator_ctrlrange[:, 1]
    return dp.Controller(env_cfg.to_dict(), geom, None, tau_max, float(mj_model.opt.timestep))


def _inputs(seed: int = 0):
    """Random actions [TICKS, 7] (some saturated), commands [TICKS, 3] and joint readings."""
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1.3, 1.3, (TICKS, layout.ACTION_SIZE))
    # Held for a few ticks at a time, like a policy, so that legs latch several values.
    actions = np.repeat(actions[::4], 4, axis=0)[:TICKS]
    angle = rng.uniform(-np.pi, np.pi)
    command = np.tile([0.4 * np.cos(angle), 0.4 * np.sin(angle), 0.0], (TICKS, 1))
    command[TICKS // 2 :, :2] *= -1.0  # a heading change halfway
    stance = np.tile([0.0, np.deg2rad(60.0), np.deg2rad(-154.67)], constants.NUM_LEGS)
    n = TICKS * 5
    q = stance + 0.15 * rng.standard_normal((n, constants.NUM_JOINTS))
    qd = 2.0 * rng.standard_normal((n, constants.NUM_JOINTS))
    return actions, command, q, qd


def _run_jax(env_cfg, mj_model, actions, command, q, qd):
    """The env's substep sequence in JAX; returns feet, q_des, tau per substep and lifts."""
    gp = gait.GaitParams.from_config(env_cfg.gait)
    tp = trajectory.TrajectoryParams.from_config(env_cfg.trajectory)
    geom = kinematics.LegGeometry.from_model(mj_model)
    smc = control.SMCParams.from_config(env_cfg.control.smc)
    footholds = kinematics.nominal_footholds(env_cfg.kinematics, geom)
    dt = float(mj_model.opt.timestep)
    tau_max = jp.asarray(mj_model.actuator_ctrlrange[:, 1])
    heading = vkenv.VkHexEnv._heading

    @jax.jit
    def to_command(action, cmd):
        return gait.action_to_command(jp.clip(action, -1.0, 1.0), heading(cmd), gp)

    @jax.jit
    def substep(gstate, cstate, q_prev, gcmd, q, qd):
        gstate = gait.step(gstate, gcmd, gp, dt)
        feet = footholds + trajectory.foot_offsets(gstate, tp)
        q_des = kinematics.ik_body(feet, geom)
        qd_des = (q_des - q_prev) / dt
        tau, cstate = control.smc_torque(smc, cstate, q_des, qd_des, q, qd, tau_max, dt)
        return gstate, cstate, q_des, feet, tau

    cmd0 = gait.rhythmic_command(env_cfg.initial_gait, 0.0, jp.array([1.0, 0.0]))
    gcmd = to_command(gait.command_to_action(cmd0, gp), jp.asarray(command[0]))
    gstate = gait.init_state(gcmd, gp)
    q_prev = kinematics.ik_body(footholds + trajectory.foot_offsets(gstate, tp), geom)
    cstate = control.smc_init(constants.NUM_JOINTS)
    out = {"feet": [], "q_des": [], "tau": [], "lifts": 0}
    k = 0
    for t in range(TICKS):
        gcmd = to_command(jp.asarray(actions[t]), jp.asarray(command[t]))
        for _ in range(5):
            clock = np.asarray(gstate.clock)
            gstate, cstate, q_prev, feet, tau = substep(
                gstate, cstate, q_prev, gcmd, jp.asarray(q[k]), jp.asarray(qd[k])
            )
            out["lifts"] += int(np.sum(np.asarray(gstate.clock) < clock))
            out["feet"].append(np.asarray(feet))
            out["q_des"].append(np.asarray(q_prev))
            out["tau"].append(np.asarray(tau))
            k += 1
    return {key: np.asarray(v) for key, v in out.items()}


def _run_numpy(ctrl: dp.Controller, actions, command, q, qd):
    ctrl.reset(command[0])
    out = {"feet": [], "q_des": [], "tau": []}
    k = 0
    for t in range(TICKS):
        ctrl.set_action(actions[t], command[t])
        for _ in range(ctrl.n_substeps):
            ctrl.substep(q[k], qd[k])
            out["feet"].append(ctrl.last.feet)
            out["q_des"].append(ctrl.last.q_des)
            out["tau"].append(ctrl.last.tau)
            k += 1
    return {key: np.asarray(v) for key, v in out.items()}


@pytest.fixture(scope="module")
def inputs():
    return _inputs()


@pytest.fixture(scope="module")
def numpy_run(np_controller, inputs):
    return _run_numpy(np_controller, *inputs)


def _max_errors(a, b) -> dict[str, float]:
    return {k: float(np.max(np.abs(a[k] - b[k]))) for k in ("feet", "q_des", "tau")}


def test_parity_float64(env_cfg, mj_model, inputs, numpy_run):
    """With JAX in float64 the two implementations agree to rounding."""
    with jax.enable_x64(True):
        ref = _run_jax(env_cfg, mj_model, *inputs)
    assert ref["lifts"] >= 15, "too few latch events to test latching"
    err = _max_errors(ref, numpy_run)
    print("float64 parity", err)
    # Not bit-exact: vkhex.control stores the SMC gains as float32 (0.05 -> 0.0500000007),
    # and near the folded ankle (q3 -> -178 deg) the IK maps 1 m of foot error to ~200 rad.
    assert err["feet"] < 1e-8 and err["q_des"] < 1e-6 and err["tau"] < 1e-5


def test_parity_float32(env_cfg, mj_model, inputs, numpy_run):
    """The env's float32 hierarchy vs the float64 runtime.

    Foot targets agree to ~2e-6 m (float32 phase clock). Near the folded ankle the IK
    turns that into up to ~4e-4 rad, and the finite-difference q̇_des = Δq_des / 2 ms and
    the SMC gain (eta2 = 60 /s) into up to ~1e-2 N·m; the typical step is far closer.
    """
    ref = _run_jax(env_cfg, mj_model, *inputs)
    err = _max_errors(ref, numpy_run)
    per_step = {k: np.max(np.abs(ref[k] - numpy_run[k]), axis=1) for k in ("q_des", "tau")}
    med = {k: float(np.median(v)) for k, v in per_step.items()}
    print("float32 parity max", err, "median", med)
    assert err["feet"] < 1e-5
    assert err["q_des"] < 2e-3 and med["q_des"] < 1e-5
    assert err["tau"] < 5e-2 and med["tau"] < 2e-3


@pytest.mark.parametrize(("step_residual", "offset_prior"), [(None, None), (0.05, "tripod")])
def test_action_mapping_matches_jax(step_residual, offset_prior):
    """The default config's action <-> command mapping (offset seam included), and
    the time-to-gait presets' residual step and tripod offset prior."""
    cfg = vkenv.default_config().gait
    cfg.step_residual = step_residual
    cfg.offset_prior = offset_prior
    jgp, ngp = gait.GaitParams.from_config(cfg), dgait.GaitParams.from_config(cfg.to_dict())
    assert ngp.offset_seam == jgp.offset_seam > 0.0
    assert ngp.step_residual == jgp.step_residual == step_residual
    np.testing.assert_allclose(ngp.offset_center, jgp.offset_center)
    heading = np.array([0.6, 0.8])
    rng = np.random.default_rng(4)
    for a in rng.uniform(-1.0, 1.0, (20, layout.ACTION_SIZE)):
        speed = float(rng.uniform(0.0, 0.6))
        jc = gait.action_to_command(jp.asarray(a, jp.float32), jp.asarray(heading), jgp, speed)
        nc = dgait.action_to_command(a, heading, ngp, speed)
        np.testing.assert_allclose(nc.offsets, np.asarray(jc.offsets), atol=1e-6)
        np.testing.assert_allclose([nc.duty, nc.step_length], [jc.duty, jc.step_length], atol=1e-6)
        back = dgait.command_to_action(nc, ngp, speed)
        want = np.asarray(gait.command_to_action(jc, jgp, speed))
        np.testing.assert_allclose(back, want, atol=2e-5)


@pytest.mark.parametrize("variant", ["live_support_speed", "latch_mean"])
def test_planner_options_match_jax(variant):
    """The NumPy planner against the JAX one under random commands, per option."""
    cfg = vkenv.default_config().gait
    cfg[variant.replace("latch_mean", "latch")] = "mean" if variant == "latch_mean" else True
    jgp, ngp = gait.GaitParams.from_config(cfg), dgait.GaitParams.from_config(cfg.to_dict())
    assert getattr(jgp, variant) and getattr(ngp, variant)
    rng = np.random.default_rng(5)
    actions = rng.uniform(-1.0, 1.0, (150, layout.ACTION_SIZE))
    heading = np.array([0.8, -0.6])
    first = gait.action_to_command(jp.asarray(actions[0], jp.float32), jp.asarray(heading), jgp)
    js = gait.init_state(first, jgp)
    ns = dgait.init_state(dgait.action_to_command(actions[0], heading, ngp), ngp)
    jstep = jax.jit(lambda s, c: gait.step(s, c, jgp, 0.002))
    for a in actions:
        jc = gait.action_to_command(jp.asarray(a, jp.float32), jp.asarray(heading), jgp)
        nc = dgait.action_to_command(a, heading, ngp)
        for _ in range(5):
            js, ns = jstep(js, jc), dgait.step(ns, nc, ngp, 0.002)
        for f in ("clock", "duty", "touchdown", "liftoff", "support", "command_sum"):
            np.testing.assert_allclose(
                np.asarray(getattr(js, f)), getattr(ns, f), rtol=1e-5, atol=1e-4, err_msg=f
            )


def test_pd_matches_jax(env_cfg):
    rng = np.random.default_rng(3)
    q_des, qd_des, q, qd = rng.standard_normal((4, constants.NUM_JOINTS))
    tau_max = np.full(constants.NUM_JOINTS, 2.7)
    with jax.enable_x64(True):
        want = control.pd_torque(
            control.PDParams.from_config(env_cfg.control.pd), q_des, qd_des, q, qd, tau_max
        )
    got = dcontrol.pd_torque(
        dcontrol.PDParams.from_config(env_cfg.control.pd.to_dict()), q_des, qd_des, q, qd, tau_max
    )
    np.testing.assert_allclose(got, np.asarray(want), atol=1e-9)


def test_rhythmic_gaits_match_jax():
    assert set(dgait.RHYTHMIC_GAITS) == set(gait.RHYTHMIC_GAITS)
    for name, (duty, offsets) in gait.RHYTHMIC_GAITS.items():
        d_duty, d_offsets = dgait.RHYTHMIC_GAITS[name]
        assert d_duty == duty and tuple(d_offsets) == tuple(offsets)


def test_observation_follows_layout(np_controller):
    rng = np.random.default_rng(1)
    s = dp.Sensors(
        base_linvel=rng.standard_normal(3),
        base_angvel=rng.standard_normal(3),
        base_height=0.3,
        q=np.zeros(constants.NUM_JOINTS),
        qd=np.zeros(constants.NUM_JOINTS),
        target_vel=np.array([0.2, 0.1, 0.0]),
    )
    np_controller.reset(s.target_vel)
    np_controller.set_action(np.linspace(-0.9, 0.9, layout.ACTION_SIZE), s.target_vel)
    parts = {
        "base_linvel": s.base_linvel,
        "base_angvel": s.base_angvel,
        "base_height": [s.base_height],
        "last_action": np.linspace(-0.9, 0.9, layout.ACTION_SIZE),
        "target_vel": s.target_vel,
    }
    want = np.concatenate([parts[name] for name, _ in layout.OBS_LAYOUT])
    np.testing.assert_array_equal(np_controller.observation(s), want)


def test_no_forbidden_imports_in_source():
    """No module of vkhex.deploy imports JAX, Flax, Brax or MuJoCo, at any depth."""
    for path in DEPLOY_DIR.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            for name in names:
                assert name.split(".")[0] not in FORBIDDEN, f"{path.name} imports {name}"
                if name.startswith("vkhex.") and not name.startswith("vkhex.deploy"):
                    assert name in ("vkhex.constants", "vkhex.layout"), f"{path.name}: {name}"


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    run = export.write_random_run(tmp_path_factory.mktemp("deploy_run") / "run", "sac")
    bundle = export.make_bundle(run)
    npz = export.write_npz(bundle, run / "export" / "policy.npz")
    export.write_onnx(bundle, run / "export" / "policy.onnx")
    return npz


def test_tick_with_jax_blocked(exported):
    """A fresh interpreter where importing jax/flax/brax/mujoco raises runs a tick."""
    script = textwrap.dedent(
        f"""
        import importlib.abc, sys
        BLOCKED = {FORBIDDEN!r}
        class Block(importlib.abc.MetaPathFinder):
            def find_spec(self, name, path=None, target=None):
                if name.split(".")[0] in BLOCKED:
                    raise ImportError(f"blocked: {{name}}")
                return None
        sys.meta_path.insert(0, Block())
        import json
        import numpy as np
        from vkhex import deploy
        bundle = deploy.load_bundle({str(exported)!r})
        out = {{}}
        for name, policy in (("numpy", deploy.NumpyPolicy(bundle)),
                             ("onnx", deploy.OnnxPolicy({str(exported.with_suffix(".onnx"))!r}))):
            ctrl = deploy.Controller.from_bundle(bundle, policy=policy)
            q = ctrl.reset(np.array([0.3, 0.0, 0.0]))
            s = deploy.Sensors(np.zeros(3), np.zeros(3), ctrl.stance_height, q,
                               np.zeros(18), np.array([0.3, 0.0, 0.0]))
            cmd = ctrl.tick(s)
            assert cmd.tau.shape == (ctrl.n_substeps, 18) and np.all(np.isfinite(cmd.tau))
            out[name] = ctrl.last_action.tolist()
        loaded = sorted(m for m in sys.modules if m.split(".")[0] in BLOCKED)
        print(json.dumps({{"loaded": loaded, **out}}))
        """
    )
    root = pathlib.Path(__file__).resolve().parent.parent
    res = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, cwd=root, timeout=120
    )
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert out["loaded"] == []
    np.testing.assert_allclose(out["numpy"], out["onnx"], atol=1e-5)
