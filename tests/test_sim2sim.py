"""eval.sim2sim end to end on a random-init policy; the shared terminations on native
MuJoCo (NumPy) against the env's (MJX), and sim2sim's randomization against the config."""

from __future__ import annotations

import json
import pathlib
import subprocess
import sys

import jax
import jax.numpy as jp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from eval import sim2sim
from vkhex import constants
from vkhex.learn import export
from vkhex.robot import terminations
from vkhex.sim import env as vkenv


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    # The paper's 17-D observation (what write_random_run's networks and the exporter
    # take) and a rhythmic start (deploy.Controller.reset takes a gait name).
    cfg = vkenv.default_config()
    cfg.obs.planner_state = False
    cfg.initial_gait = "tripod"
    out = tmp_path_factory.mktemp("s2s") / "run"
    return export.write_random_run(out, "sac", seed=1, env_config=cfg)


def test_end_to_end(run_dir, tmp_path):
    """A fresh interpreter: exports in a subprocess, runs 1 s randomized, writes JSON."""
    out = tmp_path / "s2s.json"
    cmd = [sys.executable, "-m", "eval.sim2sim", str(run_dir), "--speeds", "0.2"]
    cmd += ["--seconds", "1", "--warmup", "0.2", "--randomize", "--json", str(out)]
    root = pathlib.Path(__file__).resolve().parent.parent
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=root)
    assert res.returncode == 0, res.stderr
    rows = json.loads(out.read_text())["rows"]
    assert len(rows) == 1 and rows[0]["cmd"] == 0.2
    ep = rows[0]["episodes"][0]
    assert np.isfinite(ep["mean_speed"]) and ep["mass"] != pytest.approx(10.0, abs=1e-9)
    # 1 s rounded up to whole decisions of a gait cycle (2 x 0.7 s).
    assert 0.0 < ep["seconds"] <= 1.4 + 1e-9
    assert (run_dir / "export" / "policy.onnx").exists()


def test_tripod_walks(run_dir):
    """The planner alone (fixed tripod action) walks at the commanded speed natively."""
    from vkhex import deploy

    bundle = deploy.load_bundle(sim2sim._bundle_path(run_dir))
    ep = sim2sim.run_episode(bundle, None, 0.3, 3.0, gait="tripod", warmup=1.0)
    assert not ep["fell"]
    assert ep["mean_speed"] == pytest.approx(0.3, rel=0.1)
    assert 0.5 < ep["cot"] < 5.0


@pytest.fixture(scope="module")
def env():
    return vkenv.VkHexEnv()


def _poses():
    """Standing, fallen on the side, leg through the floor, crossed legs, sunk."""
    m = mujoco.MjModel.from_xml_path(str(constants.SCENE_XML))
    ids = sim2sim.Ids.of(m).joints
    rng = np.random.default_rng(0)
    stance = np.tile([0.0, np.deg2rad(60.0), np.deg2rad(-154.67)], constants.NUM_LEGS)
    poses = []
    for k in range(12):
        qpos = m.qpos0.copy()
        qpos[ids.root_qadr + 2] = 0.30 - 0.02 * k
        angle = 0.15 * k * rng.uniform(-1, 1)
        axis = rng.standard_normal(3)
        axis /= np.linalg.norm(axis)
        qpos[ids.root_qadr + 3 : ids.root_qadr + 7] = [
            np.cos(angle / 2),
            *(np.sin(angle / 2) * axis),
        ]
        qpos[ids.qadr] = stance + 0.4 * (k % 3) * rng.standard_normal(constants.NUM_JOINTS)
        poses.append(qpos)
    return m, ids, poses


def test_terminations_match_env(env):
    """vkhex.robot.terminations on native MjData (NumPy, as sim2sim runs it) flags the same
    conditions as the env on mjx.Data (jitted JAX), pose by pose."""
    m, _, poses = _poses()
    ids = sim2sim.Ids.of(m)
    params = terminations.TerminationParams.from_config(env.config.termination)
    check = jax.jit(
        lambda q: env._terminations(mjx.forward(env.sys, mjx.make_data(env.sys).replace(qpos=q)))[0]
    )
    d = mujoco.MjData(m)
    seen = set()
    for qpos in poses:
        d.qpos[:] = qpos
        mujoco.mj_forward(m, d)
        pose = terminations.pose(d, ids.term)
        assert isinstance(pose.torso_rot, np.ndarray) and pose.torso_rot.shape == (3, 3)
        got = terminations.check(pose, terminations.sizes(m, ids.term), params)
        want = {k: bool(v) for k, v in check(jp.asarray(qpos)).items()}
        assert {k: bool(v) for k, v in got.items()} == want
        reason = sim2sim.fall_reason(m, d, ids, params)
        assert reason == next((k for k in terminations.CONDITIONS if want[k]), None)
        seen |= {k for k, v in want.items() if v}
    assert len(seen) >= 3, f"poses trigger too few conditions: {seen}"


def test_randomization_ranges(env):
    """Each Table 3 field moves, within the env config's ranges."""
    m0 = mujoco.MjModel.from_xml_path(str(constants.SCENE_XML))
    ids = sim2sim.Ids.of(m0)
    torso = ids.joints.torso
    cfg = env.config.randomization.to_dict()
    for seed in range(5):
        m = sim2sim.randomize_model(
            mujoco.MjModel.from_xml_path(str(constants.SCENE_XML)), ids, cfg,
            np.random.default_rng(seed),
        )  # fmt: skip
        dcom = m.body_ipos[torso] - m0.body_ipos[torso]
        assert np.all(np.abs(dcom) <= cfg["com_offset"]) and np.any(dcom != 0)
        dm = m.body_mass[ids.leg_bodies] - m0.body_mass[ids.leg_bodies]
        assert np.all(np.abs(dm) <= cfg["link_mass_offset"] + 1e-12)
        scale = m.actuator_ctrlrange[:, 1] / m0.actuator_ctrlrange[:, 1]
        assert np.all((scale >= 0.8) & (scale <= 1.2)) and np.ptp(scale) > 0
        mu = m.geom_friction[ids.friction_geoms, 0]
        assert np.all(mu == mu[0]) and cfg["friction"][0] <= mu[0] <= cfg["friction"][1]
        ratio = m.body_inertia[1:] / m0.body_inertia[1:]
        assert np.all((ratio >= 0.8 - 1e-12) & (ratio <= 1.2 + 1e-12))
