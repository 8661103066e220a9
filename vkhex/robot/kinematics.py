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

Every square root, division and atan2 is guarded (``where`` on safe inputs,
floors under ``sqrt``) so that no finite target, however far (up to ~1e307 m, where
x cos q1 + y sin q1 overflows), near or degenerate (on the hip axis, at the knee),
gives NaN in the output or in its gradient (``tests/test_faults.py`` tries 1e300 m).
A non-finite target gives NaN: the robot runtime never passes one (vkhex.deploy.faults).

Everything broadcasts over the six legs (and any leading batch axes) and runs on NumPy
float64 and jax.numpy float32 inputs alike (``vkhex.robot.xp``). ``LegGeometry`` holds
float64 NumPy constants; ``vkhex.robot.mjcf.leg_geometry`` reads it from the MJCF by name,
the deploy runtime from its bundle (``LegGeometry.from_dict``).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Mapping
from types import ModuleType
from typing import TYPE_CHECKING, Any

import numpy as np

from vkhex import constants
from vkhex.robot.xp import Array, clip, namespace

if TYPE_CHECKING:
    import ml_collections

# Squared-length floor (m^2, i.e. 1 um): below it a direction is undefined and a
# fixed fallback direction is used instead, so atan2 / normalization stay smooth.
_EPS_SQ = 1e-12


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
    import ml_collections

    cfg = ml_collections.ConfigDict()
    cfg.stance_hip = 0.0
    cfg.stance_knee = float(np.deg2rad(60.0))
    cfg.stance_ankle = float(np.deg2rad(-154.67))
    return cfg


@dataclasses.dataclass(frozen=True)
class LegGeometry:
    """Leg geometry of the hexapod (float64 constants).

    Attributes:
      hip_pos: [6, 3] hip (coxa body) origins in the torso frame, m; LEGS order.
      hip_yaw: [6] leg mount yaw about body z, rad.
      l1, l2, l3: coxa, femur, tibia lengths, m (identical for all legs).
      q_min, q_max: [3] hip, knee, ankle joint limits, rad (identical for all legs).
      foot_radius: foot sphere radius, m.
    """

    hip_pos: np.ndarray
    hip_yaw: np.ndarray
    l1: float
    l2: float
    l3: float
    q_min: np.ndarray
    q_max: np.ndarray
    foot_radius: float

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> LegGeometry:
        """From ``to_dict``'s plain lists (the deploy bundle's ``geometry``)."""
        return cls(
            hip_pos=np.asarray(d["hip_pos"], np.float64).reshape(constants.NUM_LEGS, 3),
            hip_yaw=np.asarray(d["hip_yaw"], np.float64).reshape(constants.NUM_LEGS),
            l1=float(d["l1"]),
            l2=float(d["l2"]),
            l3=float(d["l3"]),
            q_min=np.asarray(d["q_min"], np.float64).reshape(3),
            q_max=np.asarray(d["q_max"], np.float64).reshape(3),
            foot_radius=float(d["foot_radius"]),
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            f.name: np.asarray(getattr(self, f.name)).tolist() for f in dataclasses.fields(self)
        }

    @functools.cached_property
    def reach_limits(self) -> tuple[float, float]:
        """Inner and outer radius (m) of the knee-up workspace annulus about the knee."""
        # The knee-up branch is q3 in [-pi, 0]; intersect it with the ankle limits.
        folded = min(max(float(self.q_min[2]), -math.pi), 0.0)
        opened = min(max(float(self.q_max[2]), -math.pi), 0.0)

        def reach(q3: float) -> float:
            sq = self.l2**2 + self.l3**2 + 2.0 * self.l2 * self.l3 * math.cos(q3)
            return math.sqrt(max(sq, _EPS_SQ))

        return reach(folded), reach(opened)


def leg_fk(q: Array, geom: LegGeometry) -> Array:
    """Foot position of a leg.

    Args:
      q: [..., 3] hip, knee, ankle angles, rad.
      geom: uses l1, l2, l3 only.
    Returns:
      [..., 3] foot (sphere centre) in the hip frame, m.
    """
    xp = namespace(q)
    q1, q2, q3 = q[..., 0], q[..., 1], q[..., 2]
    rho = geom.l1 + geom.l2 * xp.cos(q2) + geom.l3 * xp.cos(q2 + q3)
    z = geom.l2 * xp.sin(q2) + geom.l3 * xp.sin(q2 + q3)
    return xp.stack([rho * xp.cos(q1), rho * xp.sin(q1), z], axis=-1)


def leg_jacobian(q: Array, geom: LegGeometry) -> Array:
    """Analytic foot Jacobian of a leg.

    Args:
      q: [..., 3] hip, knee, ankle angles, rad.
    Returns:
      [..., 3, 3] d foot / d q, rows x, y, z of the hip frame (m/rad), columns q1..q3.
    """
    xp = namespace(q)
    q1, q2, q3 = q[..., 0], q[..., 1], q[..., 2]
    c1, s1 = xp.cos(q1), xp.sin(q1)
    tib_c, tib_s = geom.l3 * xp.cos(q2 + q3), geom.l3 * xp.sin(q2 + q3)
    fem_c, fem_s = geom.l2 * xp.cos(q2), geom.l2 * xp.sin(q2)
    rho = geom.l1 + fem_c + tib_c
    drho2, drho3 = -(fem_s + tib_s), -tib_s
    dz2, dz3 = fem_c + tib_c, tib_c
    zero = xp.zeros_like(rho)
    rows = [
        xp.stack([-rho * s1, c1 * drho2, c1 * drho3], axis=-1),
        xp.stack([rho * c1, s1 * drho2, s1 * drho3], axis=-1),
        xp.stack([zero, dz2, dz3], axis=-1),
    ]
    return xp.stack(rows, axis=-2)


def _safe_sqrt(x: Array, xp: ModuleType) -> Array:
    """sqrt with a floor, so its derivative stays finite at and below zero."""
    return xp.sqrt(xp.maximum(x, _EPS_SQ))


def leg_ik(p: Array, geom: LegGeometry) -> Array:
    """Closed-form knee-up IK of a leg, clamped to the workspace and joint limits.

    Args:
      p: [..., 3] foot target in the hip frame, m: any finite value below ~1e307 m (beyond
        it the projection onto the leg plane overflows to inf and the result is NaN).
      geom: uses l1, l2, l3, q_min, q_max.
    Returns:
      [..., 3] hip, knee, ankle angles, rad, within [q_min, q_max]. For a reachable
      target in the knee-up branch, leg_fk of the result equals p.
    """
    xp = namespace(p)
    x, y, z = p[..., 0], p[..., 1], p[..., 2]

    # On the hip axis the yaw is undefined; any yaw reaches the target, take 0.
    on_axis = x * x + y * y < _EPS_SQ
    q1 = xp.arctan2(xp.where(on_axis, 0.0, y), xp.where(on_axis, 1.0, x))
    q1 = clip(q1, geom.q_min[0], geom.q_max[0], xp)
    rho = x * xp.cos(q1) + y * xp.sin(q1)

    d1 = rho - geom.l1
    # At the knee axis the direction is undefined; fall back to straight down.
    at_knee = d1 * d1 + z * z < _EPS_SQ
    d1 = xp.where(at_knee, 0.0, d1)
    z = xp.where(at_knee, -1.0, z)
    dist = xp.sqrt(d1 * d1 + z * z)
    d_min, d_max = geom.reach_limits
    reach = clip(dist, d_min, d_max, xp)
    d1, z = d1 * (reach / dist), z * (reach / dist)

    outer, inner = geom.l2 + geom.l3, abs(geom.l2 - geom.l3)
    bend = 2.0 * xp.arctan2(
        _safe_sqrt((outer - reach) * (outer + reach), xp),
        _safe_sqrt((reach - inner) * (reach + inner), xp),
    )
    q2 = xp.arctan2(z, d1) + xp.arctan2(geom.l3 * xp.sin(bend), geom.l2 + geom.l3 * xp.cos(bend))
    q2 = xp.where(q2 > math.pi, q2 - 2.0 * math.pi, q2)
    q2 = clip(q2, geom.q_min[1], geom.q_max[1], xp)
    q3 = clip(-bend, geom.q_min[2], geom.q_max[2], xp)
    return xp.stack([q1, q2, q3], axis=-1)


def body_to_hip(p: Array, hip_pos: Array, hip_yaw: Array) -> Array:
    """[..., 3] body-frame points -> hip frames of the legs at hip_pos [..., 3] with
    yaw [...] (m); broadcasts, e.g. feet [..., 6, 3] against the six hips."""
    xp = namespace(p)
    d = p - hip_pos
    c, s = xp.cos(hip_yaw), xp.sin(hip_yaw)
    return xp.stack([c * d[..., 0] + s * d[..., 1], c * d[..., 1] - s * d[..., 0], d[..., 2]], -1)


def hip_to_body(p: Array, hip_pos: Array, hip_yaw: Array) -> Array:
    """[..., 3] hip-frame points -> body frame; inverse of body_to_hip (m)."""
    xp = namespace(p)
    c, s = xp.cos(hip_yaw), xp.sin(hip_yaw)
    rotated = xp.stack(
        [c * p[..., 0] - s * p[..., 1], s * p[..., 0] + c * p[..., 1], p[..., 2]], -1
    )
    return rotated + hip_pos


def _legs(q: Array) -> Array:
    """[..., 18] joint vector -> [..., 6, 3] (leg-major, JOINT_NAMES order)."""
    return q.reshape(q.shape[:-1] + (constants.NUM_LEGS, len(constants.JOINTS_PER_LEG)))


def fk_body(q: Array, geom: LegGeometry) -> Array:
    """Foot positions of all legs.

    Args:
      q: [..., 18] joint angles in constants.JOINT_NAMES order, rad.
    Returns:
      [..., 6, 3] foot (sphere centres) in the torso frame, m; LEGS order.
    """
    return hip_to_body(leg_fk(_legs(q), geom), geom.hip_pos, geom.hip_yaw)


def ik_body(feet: Array, geom: LegGeometry) -> Array:
    """Joint angles that put the feet at the targets (clamped, see leg_ik).

    Args:
      feet: [..., 6, 3] foot targets in the torso frame, m; LEGS order.
    Returns:
      [..., 18] joint angles in constants.JOINT_NAMES order, rad.
    """
    q = leg_ik(body_to_hip(feet, geom.hip_pos, geom.hip_yaw), geom)
    return q.reshape(q.shape[:-2] + (constants.NUM_JOINTS,))


def stance_joint_angles(cfg: Mapping[str, Any], xp: ModuleType) -> Array:
    """[18] nominal standing joint angles (rad), the same pose on every leg;
    cfg: the env config's ``kinematics`` section."""
    leg = xp.asarray([cfg["stance_hip"], cfg["stance_knee"], cfg["stance_ankle"]])
    return xp.tile(leg, constants.NUM_LEGS)


def nominal_footholds(cfg: Mapping[str, Any], geom: LegGeometry, xp: ModuleType) -> Array:
    """[6, 3] feet of the standing pose in the torso frame, m."""
    return fk_body(stance_joint_angles(cfg, xp), geom)


def stance_height(cfg: Mapping[str, Any], geom: LegGeometry, xp: ModuleType) -> float:
    """Torso-origin height above flat ground in the standing pose, m."""
    feet = nominal_footholds(cfg, geom, xp)
    return float(-xp.mean(feet[:, 2]) + geom.foot_radius)
