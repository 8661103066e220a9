"""Leg FK / IK / Jacobian: against MuJoCo's own kinematics, a NumPy reference and Table 1,
the one implementation on both backends (jitted float32 JAX, float64 NumPy)."""

from __future__ import annotations

import jax
import jax.numpy as jp
import mujoco
import numpy as np
import pytest

from vkhex import constants
from vkhex.robot import kinematics, mjcf

N_CONFIGS = 1500  # per leg (all six legs get an independent draw per configuration)


@pytest.fixture(scope="module")
def mj_model() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(str(constants.ROBOT_XML))


@pytest.fixture(scope="module")
def geom(mj_model: mujoco.MjModel) -> kinematics.LegGeometry:
    return mjcf.leg_geometry(mj_model)


@pytest.fixture(scope="module")
def g64(geom: kinematics.LegGeometry) -> dict:
    """The geometry as float64 NumPy, for the reference implementation."""
    return {k: np.asarray(v, dtype=np.float64) for k, v in geom.to_dict().items()}


@pytest.fixture(scope="module")
def fns(geom: kinematics.LegGeometry) -> dict:
    def ik_grad(p):
        return jax.grad(lambda x: jp.sum(kinematics.leg_ik(x, geom)))(p)

    return {
        "fk_body": jax.jit(lambda q: kinematics.fk_body(q, geom)),
        "ik_body": jax.jit(lambda f: kinematics.ik_body(f, geom)),
        "leg_fk": jax.jit(jax.vmap(lambda q: kinematics.leg_fk(q, geom))),
        "leg_ik": jax.jit(jax.vmap(lambda p: kinematics.leg_ik(p, geom))),
        "leg_ik_jac": jax.jit(jax.vmap(jax.jacrev(lambda p: kinematics.leg_ik(p, geom)))),
        "leg_ik_grad": jax.jit(jax.vmap(ik_grad)),
        "ik_body_grad": jax.jit(jax.vmap(jax.grad(lambda f: jp.sum(kinematics.ik_body(f, geom))))),
        "jac": jax.jit(jax.vmap(lambda q: kinematics.leg_jacobian(q, geom))),
        "jacfwd": jax.jit(jax.vmap(jax.jacfwd(lambda q: kinematics.leg_fk(q, geom)))),
    }


# ---------------------------------------------------------------- NumPy reference


def np_leg_fk(q: np.ndarray, g: dict) -> np.ndarray:
    rho = g["l1"] + g["l2"] * np.cos(q[..., 1]) + g["l3"] * np.cos(q[..., 1] + q[..., 2])
    z = g["l2"] * np.sin(q[..., 1]) + g["l3"] * np.sin(q[..., 1] + q[..., 2])
    return np.stack([rho * np.cos(q[..., 0]), rho * np.sin(q[..., 0]), z], -1)


def np_reach(g: dict) -> tuple[float, float]:
    """Annulus radii about the knee, from the law of cosines at the ankle extremes."""

    def at(q3):
        return np.sqrt(g["l2"] ** 2 + g["l3"] ** 2 + 2 * g["l2"] * g["l3"] * np.cos(q3))

    return at(max(g["q_min"][2], -np.pi)), at(min(g["q_max"][2], 0.0))


def np_leg_ik(p: np.ndarray, g: dict) -> np.ndarray:
    """Textbook acos IK in float64, one point at a time."""
    out = []
    d_min, d_max = np_reach(g)
    for x, y, z in np.asarray(p, dtype=np.float64).reshape(-1, 3):
        q1 = np.arctan2(y, x) if np.hypot(x, y) > 1e-6 else 0.0
        q1 = np.clip(q1, g["q_min"][0], g["q_max"][0])
        d1 = x * np.cos(q1) + y * np.sin(q1) - g["l1"]
        dist = np.hypot(d1, z)
        if dist < 1e-6:
            d1, z, dist = 0.0, -1.0, 1.0
        r = np.clip(dist, d_min, d_max)
        d1, z = d1 * r / dist, z * r / dist
        c3 = (r**2 - g["l2"] ** 2 - g["l3"] ** 2) / (2 * g["l2"] * g["l3"])
        q3 = -np.arccos(np.clip(c3, -1.0, 1.0))
        q2 = np.arctan2(z, d1) - np.arctan2(g["l3"] * np.sin(q3), g["l2"] + g["l3"] * np.cos(q3))
        q2 = (q2 + np.pi) % (2 * np.pi) - np.pi
        out.append(
            [
                q1,
                np.clip(q2, g["q_min"][1], g["q_max"][1]),
                np.clip(q3, g["q_min"][2], g["q_max"][2]),
            ]
        )
    return np.asarray(out).reshape(np.shape(p))


def np_to_hip(p_body: np.ndarray, g: dict) -> np.ndarray:
    """[..., 6, 3] body frame -> hip frames."""
    d = p_body - g["hip_pos"]
    c, s = np.cos(g["hip_yaw"]), np.sin(g["hip_yaw"])
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1], d[..., 2]], -1)


def np_to_body(p_hip: np.ndarray, g: dict) -> np.ndarray:
    c, s = np.cos(g["hip_yaw"]), np.sin(g["hip_yaw"])
    x, y = p_hip[..., 0], p_hip[..., 1]
    return np.stack([c * x - s * y, s * x + c * y, p_hip[..., 2]], -1) + g["hip_pos"]


def sample_branch_configs(rng: np.random.Generator, n: int, g: dict) -> np.ndarray:
    """[n, 6, 3] joint angles inside the joint limits and the IK's branch.

    The branch: knee up (q3 <= 0) and the foot in front of the hip axis (rho > 0).
    """
    lo = np.array([g["q_min"][0], g["q_min"][1], max(g["q_min"][2], -np.pi)])
    hi = np.array([g["q_max"][0], g["q_max"][1], min(g["q_max"][2], 0.0)])
    out = np.empty((0, 3))
    while len(out) < n * constants.NUM_LEGS:
        q = rng.uniform(lo, hi, size=(4 * n * constants.NUM_LEGS, 3))
        rho = g["l1"] + g["l2"] * np.cos(q[:, 1]) + g["l3"] * np.cos(q[:, 1] + q[:, 2])
        out = np.concatenate([out, q[rho > 1e-3]])
    return out[: n * constants.NUM_LEGS].reshape(n, constants.NUM_LEGS, 3)


def random_quat(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


# ---------------------------------------------------------------- (a) MuJoCo round trip


@pytest.fixture(scope="module")
def mujoco_feet(mj_model: mujoco.MjModel, g64: dict) -> tuple[np.ndarray, np.ndarray]:
    """Random configurations and MuJoCo's foot sites in the torso frame, [n,18], [n,6,3]."""
    rng = np.random.default_rng(0)
    q = sample_branch_configs(rng, N_CONFIGS, g64).reshape(N_CONFIGS, constants.NUM_JOINTS)
    data = mujoco.MjData(mj_model)
    root = mj_model.joint(constants.ROOT_JOINT).qposadr[0]
    qadr = [mj_model.joint(n).qposadr[0] for n in constants.JOINT_NAMES]
    site_ids = [mj_model.site(n).id for n in constants.FOOT_SITES]
    torso = mj_model.body(constants.ROOT_BODY).id
    feet = np.empty((N_CONFIGS, constants.NUM_LEGS, 3))
    for k in range(N_CONFIGS):
        data.qpos[root : root + 3] = rng.uniform(-2.0, 2.0, 3)
        data.qpos[root + 3 : root + 7] = random_quat(rng)
        data.qpos[qadr] = q[k]
        mujoco.mj_kinematics(mj_model, data)
        rot = data.xmat[torso].reshape(3, 3)
        feet[k] = (data.site_xpos[site_ids] - data.xpos[torso]) @ rot
    return q, feet


def test_fk_matches_mujoco(fns: dict, mujoco_feet: tuple) -> None:
    q, feet = mujoco_feet
    err = np.max(np.abs(np.asarray(fns["fk_body"](jp.asarray(q))) - feet))
    assert err < 1e-6, err


def test_ik_round_trip_through_mujoco(fns: dict, mujoco_feet: tuple) -> None:
    q, feet = mujoco_feet
    q_ik = fns["ik_body"](jp.asarray(feet))
    err = np.linalg.norm(np.asarray(fns["fk_body"](q_ik)) - feet, axis=-1)
    per_leg = err.max(axis=0)
    print(f"worst FK(IK(p)) error per leg (m): {per_leg}")
    assert np.all(per_leg < 1e-4), per_leg
    # The branch is unique, so the angles come back too (away from the stretched leg,
    # where the foot position is insensitive to the ankle).
    q_leg = q.reshape(-1, 3)
    well_bent = q_leg[:, 2] < -0.05
    dq = np.abs(np.asarray(q_ik).reshape(-1, 3) - q_leg)[well_bent]
    print(f"worst joint-angle recovery (rad), |q3| > 0.05: {dq.max(axis=0)}")
    assert dq.max() < 1e-3


def test_numpy_backend_matches_mujoco(geom: kinematics.LegGeometry, mujoco_feet: tuple) -> None:
    """The same fk_body / ik_body on float64 NumPy: MuJoCo's feet to rounding."""
    q, feet = mujoco_feet
    got = kinematics.fk_body(q, geom)
    assert isinstance(got, np.ndarray) and got.dtype == np.float64
    assert np.max(np.abs(got - feet)) < 1e-12
    q_ik = kinematics.ik_body(feet, geom)
    assert np.max(np.linalg.norm(kinematics.fk_body(q_ik, geom) - feet, axis=-1)) < 1e-9


# ---------------------------------------------------------------- (b) unreachable targets


def _knee(q1: np.ndarray, g: dict) -> np.ndarray:
    return g["l1"] * np.stack([np.cos(q1), np.sin(q1), np.zeros_like(q1)], -1)


def _ray_targets(rng, n, g, dist_range, elev_range) -> tuple[np.ndarray, np.ndarray]:
    """Targets at a distance from the knee along a ray; returns (targets, unit rays)."""
    q1 = rng.uniform(0.8 * g["q_min"][0], 0.8 * g["q_max"][0], n)
    elev = rng.uniform(*elev_range, n)
    unit = np.stack([np.cos(elev) * np.cos(q1), np.cos(elev) * np.sin(q1), np.sin(elev)], -1)
    return _knee(q1, g) + rng.uniform(*dist_range, n)[:, None] * unit, unit


def _assert_valid(q: np.ndarray, grad: np.ndarray, g: dict) -> None:
    assert np.all(np.isfinite(q)) and np.all(np.isfinite(grad))
    assert np.all(q >= g["q_min"] - 1e-6) and np.all(q <= g["q_max"] + 1e-6)


def test_far_targets_clamp_to_outer_sphere(fns: dict, g64: dict) -> None:
    rng = np.random.default_rng(1)
    p, unit = _ray_targets(rng, 256, g64, (0.55, 5.0), np.deg2rad([-80.0, 80.0]))
    q = np.asarray(fns["leg_ik"](jp.asarray(p)))
    _assert_valid(q, np.asarray(fns["leg_ik_jac"](jp.asarray(p))), g64)
    expected = _knee(np.arctan2(p[:, 1], p[:, 0]), g64) + np_reach(g64)[1] * unit
    err = np.max(np.linalg.norm(np.asarray(fns["leg_fk"](jp.asarray(q))) - expected, axis=-1))
    assert err < 1e-4, err


def test_near_targets_clamp_to_inner_sphere(fns: dict, g64: dict) -> None:
    """Too close to the knee: pushed out along the ray, where the knee limit allows."""
    rng = np.random.default_rng(2)
    d_min = np_reach(g64)[0]
    # Folding the tibia under the femur needs the target above / behind the knee:
    # in front of it the folded leg would pass the knee's lower limit.
    p, unit = _ray_targets(rng, 256, g64, (1e-3, d_min - 0.01), np.deg2rad([100.0, 250.0]))
    q = np.asarray(fns["leg_ik"](jp.asarray(p)))
    _assert_valid(q, np.asarray(fns["leg_ik_jac"](jp.asarray(p))), g64)
    q1 = np.clip(np.arctan2(p[:, 1], p[:, 0]), g64["q_min"][0], g64["q_max"][0])
    # Behind the hip axis the yaw flips and clamps; only check rays in front of it.
    front = np.abs(np.arctan2(p[:, 1], p[:, 0])) < g64["q_max"][0]
    expected = _knee(q1, g64) + d_min * unit
    err = np.linalg.norm(np.asarray(fns["leg_fk"](jp.asarray(q))) - expected, axis=-1)
    assert front.sum() > 50
    assert np.max(err[front]) < 1e-4, np.max(err[front])


def test_degenerate_and_wild_targets_are_safe(fns: dict, g64: dict) -> None:
    """Hip origin, knee point, under the hip, behind the hip, exact boundaries, huge."""
    d_min, d_max = np_reach(g64)
    rng = np.random.default_rng(3)
    special = np.array(
        [
            [0.0, 0.0, 0.0],
            [g64["l1"], 0.0, 0.0],
            [g64["l1"] + d_max, 0.0, 0.0],
            [g64["l1"], 0.0, -d_max],
            [g64["l1"], 0.0, d_min],
            [g64["l1"] - d_min, 0.0, 0.0],
            [-0.3, 0.0, -0.1],
            [-0.3, 1e-9, -0.1],
            [0.0, -0.2, -0.2],
            [1e6, -1e6, 1e6],
            [0.0, 0.0, -1e6],
        ]
    )
    wild = np.concatenate([special, rng.normal(scale=0.5, size=(512, 3))])
    q = np.asarray(fns["leg_ik"](jp.asarray(wild)))
    _assert_valid(q, np.asarray(fns["leg_ik_jac"](jp.asarray(wild))), g64)
    assert np.all(np.isfinite(np.asarray(fns["leg_ik_grad"](jp.asarray(wild)))))
    # Clamped results are reachable: solving for their own FK returns them (where the
    # foot stays in front of the hip axis, the IK's yaw branch).
    foot = np.asarray(fns["leg_fk"](jp.asarray(q)))
    in_front = np.einsum("ni,ni->n", foot[:, :2], np.stack([np.cos(q[:, 0]), np.sin(q[:, 0])], -1))
    again = np.asarray(fns["leg_ik"](jp.asarray(foot)))
    keep = in_front > 1e-3
    assert keep.sum() > 400
    assert np.max(np.abs(np.asarray(fns["leg_fk"](jp.asarray(again))) - foot)[keep]) < 1e-4


def test_under_the_hip_is_reached(fns: dict, g64: dict) -> None:
    p = np.stack([np.zeros(5), np.zeros(5), -np.linspace(0.25, 0.45, 5)], -1)
    q = fns["leg_ik"](jp.asarray(p))
    assert np.max(np.abs(np.asarray(fns["leg_fk"](q)) - p)) < 1e-4
    assert np.all(np.isfinite(np.asarray(fns["leg_ik_jac"](jp.asarray(p)))))


def test_ik_body_gradient_finite(fns: dict, g64: dict) -> None:
    rng = np.random.default_rng(4)
    feet = rng.normal(scale=1.0, size=(64, constants.NUM_LEGS, 3))
    feet[0] = g64["hip_pos"]
    assert np.all(np.isfinite(np.asarray(fns["ik_body_grad"](jp.asarray(feet)))))


# ---------------------------------------------------------------- (c) Jacobian


def test_jacobian_matches_jacfwd(fns: dict) -> None:
    rng = np.random.default_rng(5)
    q = jp.asarray(rng.uniform(-np.pi, np.pi, size=(256, 3)))
    assert np.max(np.abs(np.asarray(fns["jac"](q)) - np.asarray(fns["jacfwd"](q)))) < 1e-5


def test_jacobian_matches_finite_differences(fns: dict, g64: dict) -> None:
    rng = np.random.default_rng(6)
    q = rng.uniform(-np.pi, np.pi, size=(64, 3))
    h = 1e-6
    fd = np.stack(
        [(np_leg_fk(q + h * e, g64) - np_leg_fk(q - h * e, g64)) / (2 * h) for e in np.eye(3)],
        axis=-1,
    )
    assert np.max(np.abs(np.asarray(fns["jac"](jp.asarray(q))) - fd)) < 1e-5


# ---------------------------------------------------------------- (d) geometry


def test_geometry_is_table_1(geom: kinematics.LegGeometry) -> None:
    np.testing.assert_allclose([geom.l1, geom.l2, geom.l3], [0.1179, 0.1302, 0.3996], atol=1e-7)
    # Hips on the long sides of the 0.3866 x 0.2232 m body box.
    np.testing.assert_allclose(np.abs(geom.hip_pos[:, 1]), 0.2232 / 2, atol=1e-7)
    assert np.all(np.abs(geom.hip_pos[:, 0]) < 0.3866 / 2)
    np.testing.assert_allclose(geom.hip_pos[:, 2], 0.0, atol=1e-7)
    right = np.array([leg.startswith("R") for leg in constants.LEGS])
    assert np.all(geom.hip_pos[right, 1] < 0) and np.all(geom.hip_pos[~right, 1] > 0)
    # Each leg points outward from the body centre.
    out = np.stack([np.cos(geom.hip_yaw), np.sin(geom.hip_yaw)], -1)
    assert np.all(np.einsum("ni,ni->n", out, np.asarray(geom.hip_pos[:, :2])) > 0)
    np.testing.assert_allclose(np.rad2deg(geom.q_min), [-60.0, -90.0, -178.0], atol=1e-4)
    np.testing.assert_allclose(np.rad2deg(geom.q_max), [60.0, 120.0, 30.0], atol=1e-4)
    np.testing.assert_allclose(geom.foot_radius, 0.015, atol=1e-7)


def test_geometry_rejects_a_leg_it_cannot_model(mj_model: mujoco.MjModel) -> None:
    model = mujoco.MjModel.from_xml_path(str(constants.ROBOT_XML))
    femur = model.joint(constants.JOINT_NAMES[1]).bodyid[0]
    model.body_pos[femur, 1] = 0.01
    with pytest.raises(ValueError):
        mjcf.leg_geometry(model)
    model = mujoco.MjModel.from_xml_path(str(constants.ROBOT_XML))
    model.body_pos[femur, 0] += 0.01
    with pytest.raises(ValueError, match="link lengths"):
        mjcf.leg_geometry(model)


# ---------------------------------------------------------------- (e) jit/vmap vs NumPy


def test_body_fk_ik_match_numpy_reference(fns: dict, g64: dict) -> None:
    rng = np.random.default_rng(7)
    n = 200
    q = rng.uniform(-np.pi, np.pi, size=(n, constants.NUM_JOINTS))
    ref_feet = np_to_body(np_leg_fk(q.reshape(n, constants.NUM_LEGS, 3), g64), g64)
    np.testing.assert_allclose(np.asarray(fns["fk_body"](jp.asarray(q))), ref_feet, atol=1e-6)

    # Targets in a box around each hip: reachable, too far, too close, behind the hip.
    feet = g64["hip_pos"] + rng.uniform(-0.7, 0.7, size=(n, constants.NUM_LEGS, 3))
    ref_q = np_leg_ik(np_to_hip(feet, g64), g64).reshape(n, constants.NUM_JOINTS)
    got = np.asarray(fns["ik_body"](jp.asarray(feet)))
    # Angles are ill-conditioned only at the stretched leg and on the hip axis; there the
    # feet must still agree.
    np.testing.assert_allclose(
        np.asarray(fns["fk_body"](jp.asarray(got))),
        np_to_body(np_leg_fk(ref_q.reshape(n, constants.NUM_LEGS, 3), g64), g64),
        atol=1e-4,
    )
    frac_close = np.mean(np.abs(got - ref_q) < 1e-4)
    assert frac_close > 0.999, frac_close
    # Float64 NumPy: the same angles as the textbook IK wherever the leg is bent (at the
    # stretched leg the sqrt floor that keeps gradients finite leaves q3 ~ -4e-6 rad).
    geom = kinematics.LegGeometry.from_dict(g64)
    got64 = kinematics.ik_body(feet, geom)
    bent = np.repeat(np.abs(ref_q[:, 2::3]) > 1e-3, 3, axis=1)
    assert bent.mean() > 0.5
    assert np.max(np.abs(got64 - ref_q)[bent]) < 1e-9
    np.testing.assert_allclose(kinematics.fk_body(q, geom), ref_feet, atol=1e-14)


# ---------------------------------------------------------------- stance


def test_stance(mj_model: mujoco.MjModel, geom: kinematics.LegGeometry, g64: dict) -> None:
    cfg = kinematics.default_config()
    q = np.asarray(kinematics.stance_joint_angles(cfg, jp))
    assert q.shape == (constants.NUM_JOINTS,)
    feet = np.asarray(kinematics.nominal_footholds(cfg, geom, jp))
    assert feet.shape == (constants.NUM_LEGS, 3)
    np.testing.assert_allclose(feet, np_to_body(np_leg_fk(q.reshape(-1, 3), g64), g64), atol=1e-6)
    np.testing.assert_allclose(kinematics.ik_body(jp.asarray(feet), geom), q, atol=1e-5)

    _, q2, q3 = q[:3]
    rho = g64["l1"] + g64["l2"] * np.cos(q2) + g64["l3"] * np.cos(q2 + q3)
    height = g64["l3"] * np.sin(-(q2 + q3)) - g64["l2"] * np.sin(q2) + g64["foot_radius"]
    assert kinematics.stance_height(cfg, geom, jp) == pytest.approx(height, abs=1e-6)
    # In float64 (NumPy) the stance height is FK of the float64 stance angles.
    _, q2_64, q3_64 = kinematics.stance_joint_angles(cfg, np)[:3]
    height64 = g64["l3"] * np.sin(-(q2_64 + q3_64)) - g64["l2"] * np.sin(q2_64) + g64["foot_radius"]
    assert kinematics.stance_height(cfg, geom, np) == pytest.approx(height64, abs=1e-12)
    assert 0.28 < height < 0.32
    # The foot sits between the knee and ankle axes, splitting the load moment evenly.
    knee_lever = rho - g64["l1"]
    ankle_lever = rho - g64["l1"] - g64["l2"] * np.cos(q2)
    assert knee_lever > 0 > ankle_lever
    assert abs(knee_lever + ankle_lever) < 5e-4
    # Tripod stance: three feet carry the whole robot; both joints well under the limit.
    weight = float(np.sum(mj_model.body_mass)) * 9.81
    torque = weight / 3 * np.array([knee_lever, -ankle_lever])
    limit = mj_model.actuator(constants.ACTUATOR_NAMES[1]).ctrlrange[1]
    print(f"stance height {height:.4f} m; tripod static torque knee/ankle {torque} N.m")
    assert np.all(torque < 0.5 * limit)
