"""Leg forward / inverse kinematics and the foot Jacobian of the vkhex hexapod.

Frames and angle conventions
----------------------------
* Body frame {B}: the root free-joint body ``torso``; x forward, y left, z up.
* Leg (hip) frame {H_i}: origin at the hip yaw axis (the ``<leg>_coxa`` body
  origin, ``hip_pos[i]`` in {B}); its x axis is the leg's mount direction
  (yaw ``hip_yaw[i]`` about body z), z up. {H_i} does not turn with the hip joint.
* ``q = (q1, q2, q3)`` = (hip, knee, ankle) in rad, all zero with the leg
  stretched horizontally along its mount direction. q1 turns about +z; the knee
  and ankle hinges turn about -y of the leg, so positive q2 / q3 lift the femur /
  tibia. Links (paper Table 1): coxa L1 hip->knee, femur L2 knee->ankle, tibia
  L3 ankle->foot (foot = centre of the foot sphere).

Forward kinematics, in {H_i}::

    rho = L1 + L2 cos q2 + L3 cos(q2 + q3)       (signed reach in the leg plane)
    z   =      L2 sin q2 + L3 sin(q2 + q3)
    x   = rho cos q1,   y = rho sin q1

Inverse kinematics (closed form, paper eq. 6 corrected)
-------------------------------------------------------
1. ``q1 = atan2(y, x)``, clamped to the hip limits; the target is then projected
   onto the leg's vertical plane at that yaw: ``rho = x cos q1 + y sin q1``
   (equal to ``sqrt(x^2 + y^2)`` whenever q1 is not clamped).
2. Planar 2-link problem about the knee axis: ``d1 = rho - L1``,
   ``d2 = |(d1, z)|``. The reachable set of the femur+tibia in that plane is the
   annulus ``d_min <= d2 <= d_max`` around the knee, with
   ``d^2 = L2^2 + L3^2 + 2 L2 L3 cos q3`` evaluated at the ankle limit
   (``d_min``) and at the fully stretched leg (``d_max = L2 + L3``). A target
   outside it is moved radially (from the knee) onto the annulus: the nearest
   reachable point in the plane.
3. Ankle, knee-up branch (femur above the knee-foot line, the standing
   configuration, q3 <= 0). With the bend ``b = -q3``, the law of cosines gives
   ``tan^2(b/2) = ((L2+L3)^2 - d2^2) / (d2^2 - (L2-L3)^2)``, so
   ``q3 = -2 atan2(sqrt((L2+L3)^2 - d2^2), sqrt(d2^2 - (L2-L3)^2))``.
   This half-angle form keeps float32 precision near the stretched leg, where
   ``acos`` of the cosine loses about sqrt(eps) rad.
4. Knee: the femur direction is the knee-foot direction rotated up by the angle
   the tibia subtends at the knee,
   ``q2 = atan2(z, d1) + atan2(L3 sin b, L2 + L3 cos b)``, wrapped to (-pi, pi].
   (The paper's printed q2 mixes d1 and d2 and does not round-trip; SPEC §2.)
5. Knee and ankle are clamped to their joint limits.

Every square root, division and atan2 is guarded (``jp.where`` on safe inputs,
floors under ``sqrt``) so that no target, however far, near or degenerate (on
the hip axis, at the knee), gives NaN in the output or in its gradient.
"""

from __future__ import annotations

import jax
import jax.numpy as jp
import ml_collections
import mujoco
import numpy as np
from flax import struct

from vkhex import constants

# Squared-length floor (m^2, i.e. 1 um): below it a direction is undefined and a
# fixed fallback direction is used instead, so atan2 / normalization stay smooth.
_EPS_SQ = 1e-12
# Tolerance for the structural checks on the XML (m, rad, unit vectors).
_XML_TOL = 1e-9


def default_config() -> ml_collections.ConfigDict:
    """Nominal standing pose (rad). The paper gives no joint angles for it.

    The femur is raised 60 deg and the tibia tilted about 4.7 deg inward past
    vertical (q2 + q3 = -94.67 deg), so the foot sits horizontally between the
    knee and ankle axes. That splits the static load moment evenly between the
    two pitch joints, about 1.06 N.m each in a tripod stance of the 10 kg robot,
    against the 2.70 N.m servo limit (SPEC §1 "known tension"). The body then
    stands about 0.30 m high, not the paper's "initial height 0.1 m", which the
    paper's link lengths (L3 = 0.3996 m) cannot give with the knee above the hip.
    """
    cfg = ml_collections.ConfigDict()
    cfg.stance_hip = 0.0
    cfg.stance_knee = float(np.deg2rad(60.0))
    cfg.stance_ankle = float(np.deg2rad(-154.67))
    return cfg


def _quat_yaw(quat: np.ndarray) -> float:
    """Yaw (rad) of a MuJoCo (w, x, y, z) quaternion that must be a pure z rotation."""
    w, x, y, z = quat / np.linalg.norm(quat)
    if abs(x) > _XML_TOL or abs(y) > _XML_TOL:
        raise ValueError(f"hip mount quaternion {quat} is not a pure yaw")
    return float(2.0 * np.arctan2(z, w))


def _along_x(vec: np.ndarray, what: str) -> float:
    """Length of an offset that the leg model requires to lie on +x of its frame."""
    if abs(vec[1]) > _XML_TOL or abs(vec[2]) > _XML_TOL or vec[0] <= 0.0:
        raise ValueError(f"{what} offset {vec} is not along +x of the leg frame")
    return float(vec[0])


def _same_for_all_legs(values: list, what: str) -> np.ndarray:
    arr = np.asarray(values, dtype=np.float64)
    if np.max(np.abs(arr - arr[0])) > _XML_TOL:
        raise ValueError(f"{what} differs between legs: {arr}")
    return arr[0]


@struct.dataclass
class LegGeometry:
    """Leg geometry of the hexapod, read from the MJCF.

    Attributes:
      hip_pos: [6, 3] hip (coxa body) origins in the torso frame, m; LEGS order.
      hip_yaw: [6] leg mount yaw about body z, rad.
      l1, l2, l3: [] coxa, femur, tibia lengths, m (identical for all legs).
      q_min, q_max: [3] hip, knee, ankle joint limits, rad (identical for all legs).
      foot_radius: [] foot sphere radius, m.
    """

    hip_pos: jax.Array
    hip_yaw: jax.Array
    l1: jax.Array
    l2: jax.Array
    l3: jax.Array
    q_min: jax.Array
    q_max: jax.Array
    foot_radius: jax.Array

    @classmethod
    def from_model(cls, mj_model: mujoco.MjModel) -> LegGeometry:
        """Reads the geometry by name and checks it matches the leg model above."""
        torso_id = mj_model.body(constants.ROOT_BODY).id
        n_joint = len(constants.JOINTS_PER_LEG)
        axes = {"hip": (0.0, 0.0, 1.0), "knee": (0.0, -1.0, 0.0), "ankle": (0.0, -1.0, 0.0)}
        hip_pos, hip_yaw, lengths, q_lo, q_hi, radius = [], [], [], [], [], []
        for i, leg in enumerate(constants.LEGS):
            names = constants.JOINT_NAMES[i * n_joint : (i + 1) * n_joint]
            joints = [mj_model.joint(name) for name in names]
            for kind, joint in zip(constants.JOINTS_PER_LEG, joints, strict=True):
                if joint.type[0] != mujoco.mjtJoint.mjJNT_HINGE:
                    raise ValueError(f"{joint.name} is not a hinge")
                if np.max(np.abs(joint.axis - np.asarray(axes[kind]))) > _XML_TOL:
                    raise ValueError(f"{joint.name} axis {joint.axis}, expected {axes[kind]}")
            hip_j, knee_j, ankle_j = joints
            coxa = mj_model.body(constants.HIP_BODIES[i])
            femur = mj_model.body(int(knee_j.bodyid[0]))
            tibia = mj_model.body(int(ankle_j.bodyid[0]))
            site = mj_model.site(constants.FOOT_SITES[i])
            if (
                int(coxa.parentid[0]) != torso_id
                or int(hip_j.bodyid[0]) != coxa.id
                or int(femur.parentid[0]) != coxa.id
                or int(tibia.parentid[0]) != femur.id
                or int(site.bodyid[0]) != tibia.id
            ):
                raise ValueError(f"leg {leg}: unexpected kinematic tree")
            for body in (femur, tibia):
                if np.max(np.abs(body.quat - np.array([1.0, 0.0, 0.0, 0.0]))) > _XML_TOL:
                    raise ValueError(f"{body.name} is rotated; the leg model needs identity")
            if np.max(np.abs(hip_j.pos)) > _XML_TOL:
                raise ValueError(f"{hip_j.name} is offset from its body origin")
            hip_pos.append(np.asarray(coxa.pos))
            hip_yaw.append(_quat_yaw(np.asarray(coxa.quat)))
            lengths.append(
                (
                    _along_x(femur.pos + knee_j.pos, f"{leg} hip->knee"),
                    _along_x(tibia.pos + ankle_j.pos - knee_j.pos, f"{leg} knee->ankle"),
                    _along_x(site.pos - ankle_j.pos, f"{leg} ankle->foot"),
                )
            )
            q_lo.append([j.range[0] for j in joints])
            q_hi.append([j.range[1] for j in joints])
            radius.append(mj_model.geom(constants.FOOT_GEOMS[i]).size[0])
        l1, l2, l3 = _same_for_all_legs(lengths, "link lengths")
        return cls(
            hip_pos=jp.asarray(np.stack(hip_pos)),
            hip_yaw=jp.asarray(np.asarray(hip_yaw)),
            l1=jp.asarray(l1),
            l2=jp.asarray(l2),
            l3=jp.asarray(l3),
            q_min=jp.asarray(_same_for_all_legs(q_lo, "lower joint limits")),
            q_max=jp.asarray(_same_for_all_legs(q_hi, "upper joint limits")),
            foot_radius=jp.asarray(_same_for_all_legs(radius, "foot radius")),
        )


def load_geometry() -> LegGeometry:
    """LegGeometry of constants.ROBOT_XML."""
    return LegGeometry.from_model(mujoco.MjModel.from_xml_path(str(constants.ROBOT_XML)))


def leg_fk(q: jax.Array, geom: LegGeometry) -> jax.Array:
    """Foot position of one leg.

    Args:
      q: [..., 3] hip, knee, ankle angles, rad.
      geom: uses l1, l2, l3 only.
    Returns:
      [..., 3] foot (sphere centre) in the hip frame, m.
    """
    q1, q2, q3 = q[..., 0], q[..., 1], q[..., 2]
    rho = geom.l1 + geom.l2 * jp.cos(q2) + geom.l3 * jp.cos(q2 + q3)
    z = geom.l2 * jp.sin(q2) + geom.l3 * jp.sin(q2 + q3)
    return jp.stack([rho * jp.cos(q1), rho * jp.sin(q1), z], axis=-1)


def leg_jacobian(q: jax.Array, geom: LegGeometry) -> jax.Array:
    """Analytic foot Jacobian of one leg.

    Args:
      q: [..., 3] hip, knee, ankle angles, rad.
    Returns:
      [..., 3, 3] d foot / d q, rows x, y, z of the hip frame (m/rad), columns q1..q3.
    """
    q1, q2, q3 = q[..., 0], q[..., 1], q[..., 2]
    c1, s1 = jp.cos(q1), jp.sin(q1)
    tib_c, tib_s = geom.l3 * jp.cos(q2 + q3), geom.l3 * jp.sin(q2 + q3)
    fem_c, fem_s = geom.l2 * jp.cos(q2), geom.l2 * jp.sin(q2)
    rho = geom.l1 + fem_c + tib_c
    drho2, drho3 = -(fem_s + tib_s), -tib_s
    dz2, dz3 = fem_c + tib_c, tib_c
    zero = jp.zeros_like(rho)
    rows = [
        jp.stack([-rho * s1, c1 * drho2, c1 * drho3], axis=-1),
        jp.stack([rho * c1, s1 * drho2, s1 * drho3], axis=-1),
        jp.stack([zero, dz2, dz3], axis=-1),
    ]
    return jp.stack(rows, axis=-2)


def _reach_limits(geom: LegGeometry) -> tuple[jax.Array, jax.Array]:
    """Inner and outer radius (m) of the knee-up workspace annulus about the knee."""
    # The knee-up branch is q3 in [-pi, 0]; intersect it with the ankle limits.
    q3_folded = jp.clip(geom.q_min[2], -jp.pi, 0.0)
    q3_open = jp.clip(geom.q_max[2], -jp.pi, 0.0)

    def reach(q3: jax.Array) -> jax.Array:
        sq = geom.l2**2 + geom.l3**2 + 2.0 * geom.l2 * geom.l3 * jp.cos(q3)
        return jp.sqrt(jp.maximum(sq, _EPS_SQ))

    return reach(q3_folded), reach(q3_open)


def _safe_sqrt(x: jax.Array) -> jax.Array:
    """sqrt with a floor, so its derivative stays finite at and below zero."""
    return jp.sqrt(jp.maximum(x, _EPS_SQ))


def leg_ik(p: jax.Array, geom: LegGeometry) -> jax.Array:
    """Closed-form knee-up IK of one leg, clamped to the workspace and joint limits.

    Args:
      p: [..., 3] foot target in the hip frame, m (any value).
      geom: uses l1, l2, l3, q_min, q_max.
    Returns:
      [..., 3] hip, knee, ankle angles, rad, within [q_min, q_max]. For a reachable
      target in the knee-up branch, leg_fk of the result equals p.
    """
    x, y, z = p[..., 0], p[..., 1], p[..., 2]

    # On the hip axis the yaw is undefined; any yaw reaches the target, take 0.
    on_axis = x * x + y * y < _EPS_SQ
    q1 = jp.arctan2(jp.where(on_axis, 0.0, y), jp.where(on_axis, 1.0, x))
    q1 = jp.clip(q1, geom.q_min[0], geom.q_max[0])
    rho = x * jp.cos(q1) + y * jp.sin(q1)

    d1 = rho - geom.l1
    # At the knee axis the direction is undefined; fall back to straight down.
    at_knee = d1 * d1 + z * z < _EPS_SQ
    d1 = jp.where(at_knee, 0.0, d1)
    z = jp.where(at_knee, -1.0, z)
    dist = jp.sqrt(d1 * d1 + z * z)
    d_min, d_max = _reach_limits(geom)
    reach = jp.clip(dist, d_min, d_max)
    d1, z = d1 * (reach / dist), z * (reach / dist)

    outer, inner = geom.l2 + geom.l3, jp.abs(geom.l2 - geom.l3)
    bend = 2.0 * jp.arctan2(
        _safe_sqrt((outer - reach) * (outer + reach)),
        _safe_sqrt((reach - inner) * (reach + inner)),
    )
    q2 = jp.arctan2(z, d1) + jp.arctan2(geom.l3 * jp.sin(bend), geom.l2 + geom.l3 * jp.cos(bend))
    q2 = jp.where(q2 > jp.pi, q2 - 2.0 * jp.pi, q2)
    q2 = jp.clip(q2, geom.q_min[1], geom.q_max[1])
    q3 = jp.clip(-bend, geom.q_min[2], geom.q_max[2])
    return jp.stack([q1, q2, q3], axis=-1)


def body_to_hip(p: jax.Array, hip_pos: jax.Array, hip_yaw: jax.Array) -> jax.Array:
    """[..., 3] body-frame point -> hip frame of the leg at hip_pos [3] with yaw [] (m)."""
    d = p - hip_pos
    c, s = jp.cos(hip_yaw), jp.sin(hip_yaw)
    return jp.stack([c * d[..., 0] + s * d[..., 1], c * d[..., 1] - s * d[..., 0], d[..., 2]], -1)


def hip_to_body(p: jax.Array, hip_pos: jax.Array, hip_yaw: jax.Array) -> jax.Array:
    """[..., 3] hip-frame point -> body frame; inverse of body_to_hip (m)."""
    c, s = jp.cos(hip_yaw), jp.sin(hip_yaw)
    rotated = jp.stack(
        [c * p[..., 0] - s * p[..., 1], s * p[..., 0] + c * p[..., 1], p[..., 2]], -1
    )
    return rotated + hip_pos


def _legs(q: jax.Array) -> jax.Array:
    """[..., 18] joint vector -> [..., 6, 3] (leg-major, JOINT_NAMES order)."""
    return q.reshape(q.shape[:-1] + (constants.NUM_LEGS, len(constants.JOINTS_PER_LEG)))


def fk_body(q: jax.Array, geom: LegGeometry) -> jax.Array:
    """Foot positions of all legs.

    Args:
      q: [..., 18] joint angles in constants.JOINT_NAMES order, rad.
    Returns:
      [..., 6, 3] foot (sphere centres) in the torso frame, m; LEGS order.
    """

    def one_leg(q_leg: jax.Array, hip_pos: jax.Array, hip_yaw: jax.Array) -> jax.Array:
        return hip_to_body(leg_fk(q_leg, geom), hip_pos, hip_yaw)

    return jax.vmap(one_leg, in_axes=(-2, 0, 0), out_axes=-2)(_legs(q), geom.hip_pos, geom.hip_yaw)


def ik_body(feet: jax.Array, geom: LegGeometry) -> jax.Array:
    """Joint angles that put the feet at the targets (clamped, see leg_ik).

    Args:
      feet: [..., 6, 3] foot targets in the torso frame, m; LEGS order.
    Returns:
      [..., 18] joint angles in constants.JOINT_NAMES order, rad.
    """

    def one_leg(foot: jax.Array, hip_pos: jax.Array, hip_yaw: jax.Array) -> jax.Array:
        return leg_ik(body_to_hip(foot, hip_pos, hip_yaw), geom)

    q = jax.vmap(one_leg, in_axes=(-2, 0, 0), out_axes=-2)(feet, geom.hip_pos, geom.hip_yaw)
    return q.reshape(q.shape[:-2] + (constants.NUM_JOINTS,))


def stance_joint_angles(cfg: ml_collections.ConfigDict) -> jax.Array:
    """[18] nominal standing joint angles (rad), the same pose on every leg."""
    leg = jp.asarray([cfg.stance_hip, cfg.stance_knee, cfg.stance_ankle])
    return jp.tile(leg, constants.NUM_LEGS)


def nominal_footholds(cfg: ml_collections.ConfigDict, geom: LegGeometry) -> jax.Array:
    """[6, 3] feet of the standing pose in the torso frame, m."""
    return fk_body(stance_joint_angles(cfg), geom)


def stance_height(cfg: ml_collections.ConfigDict, geom: LegGeometry) -> float:
    """Torso-origin height above flat ground in the standing pose, m."""
    feet = nominal_footholds(cfg, geom)
    return float(-jp.mean(feet[:, 2]) + geom.foot_radius)
