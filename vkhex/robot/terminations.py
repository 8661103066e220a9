"""Episode terminations (paper §3.5) from the robot's positions and rotations.

Each condition is its own function of arrays, exact for a flat floor at z = 0:

* ``roll_pitch``: torso roll or pitch beyond ``max_roll`` / ``max_pitch`` rad;
* ``height``: torso centre below ``min_height`` m;
* ``link_ground``: the torso box or a leg link capsule (every link but the feet) below
  ``ground_margin`` m, i.e. touching the floor;
* ``self_collision``: the femur [knee, ankle] or shank [ankle, foot] segments of two
  neighbouring legs (``NEIGHBOURS``) closer than their radii plus ``self_collision_margin``
  (``self_clearance``, the gap itself, is what the env's clearance reward term reads);
* ``exploded``: non-finite physics or a joint speed beyond ``max_qvel``.

The MJX env evaluates them on ``mjx.Data`` (jax.numpy, jitted) and ``eval.sim2sim`` on
native ``mujoco.MjData`` (NumPy): ``pose`` and ``sizes`` read the same fields from either
(the ids come from ``vkhex.robot.mjcf.termination_ids``), so the two cannot drift.
MJX collides only the feet and torso with the floor; the other contacts are these checks.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any, NamedTuple

import numpy as np

from vkhex import constants
from vkhex.robot.xp import Array, clip, namespace

# Neighbouring legs whose links can meet: consecutive on a side, and across the front and
# rear ends of the body.
NEIGHBOUR_LEGS: tuple[tuple[str, str], ...] = (
    ("RF", "RM"),
    ("RM", "RR"),
    ("LF", "LM"),
    ("LM", "LR"),
    ("RF", "LF"),
    ("RR", "LR"),
)
NEIGHBOURS: np.ndarray = np.array(
    [(constants.LEGS.index(a), constants.LEGS.index(b)) for a, b in NEIGHBOUR_LEGS], np.int32
)
CONDITIONS: tuple[str, ...] = ("roll_pitch", "height", "link_ground", "self_collision")


@dataclasses.dataclass(frozen=True)
class TerminationParams:
    """Limits from the env config's ``termination`` section (units in vkhex.sim.env)."""

    max_roll: float
    max_pitch: float
    min_height: float
    ground_margin: float
    self_collision_margin: float
    max_qvel: float

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any]) -> TerminationParams:
        return cls(**{f.name: float(cfg[f.name]) for f in dataclasses.fields(cls)})


@dataclasses.dataclass(frozen=True)
class TerminationIds:
    """Model addresses the checks read, resolved by name (``mjcf.termination_ids``).

    root_qadr: qpos address of the free joint; torso: body id; torso_geom: geom id;
    link_geoms: [18] leg link capsules (constants.LINK_GEOMS); foot_sites: [6];
    femur_bodies, tibia_bodies: [6] (their origins are the knee and ankle axes);
    femur_geom, foot_geom: geom ids whose radii size the leg segments.
    """

    root_qadr: int
    torso: int
    torso_geom: int
    link_geoms: np.ndarray
    foot_sites: np.ndarray
    femur_bodies: np.ndarray
    tibia_bodies: np.ndarray
    femur_geom: int
    foot_geom: int


class Pose(NamedTuple):
    """What the checks read from the simulator, world frame, m.

    torso_rot: [3, 3] torso body rotation (body -> world). base_height: [] torso centre z.
    torso_geom_pos: [3], torso_geom_rot: [3, 3] the torso box. link_pos: [L, 3],
    link_rot: [L, 3, 3] the link capsules. knee, ankle, foot: [6, 3] leg joint axes and
    foot centres.
    """

    torso_rot: Array
    base_height: Array
    torso_geom_pos: Array
    torso_geom_rot: Array
    link_pos: Array
    link_rot: Array
    knee: Array
    ankle: Array
    foot: Array


class Sizes(NamedTuple):
    """Geometry of the checked bodies, m: torso_half [3] box half-extents; link_radius,
    link_half_len [L] capsules; segment_radii [2] of the femur and the shank (foot)."""

    torso_half: Array
    link_radius: Array
    link_half_len: Array
    segment_radii: Array


def pose(data: Any, ids: TerminationIds) -> Pose:
    """The Pose of a ``mujoco.MjData`` (rotations stored [n, 9]) or an ``mjx.Data``
    ([n, 3, 3]) after kinematics; the same fields of either."""
    xmat = data.xmat.reshape(-1, 3, 3) if data.xmat.shape[-1] == 9 else data.xmat
    gmat = data.geom_xmat.reshape(-1, 3, 3) if data.geom_xmat.shape[-1] == 9 else data.geom_xmat
    return Pose(
        torso_rot=xmat[ids.torso],
        base_height=data.qpos[ids.root_qadr + 2],
        torso_geom_pos=data.geom_xpos[ids.torso_geom],
        torso_geom_rot=gmat[ids.torso_geom],
        link_pos=data.geom_xpos[ids.link_geoms],
        link_rot=gmat[ids.link_geoms],
        knee=data.xpos[ids.femur_bodies],
        ankle=data.xpos[ids.tibia_bodies],
        foot=data.site_xpos[ids.foot_sites],
    )


def sizes(model: Any, ids: TerminationIds) -> Sizes:
    """Sizes of a ``mujoco.MjModel`` or an ``mjx.Model`` (``geom_size``)."""
    xp = namespace(model.geom_size)
    g = model.geom_size
    return Sizes(
        torso_half=g[ids.torso_geom],
        link_radius=g[ids.link_geoms, 0],
        link_half_len=g[ids.link_geoms, 1],
        segment_radii=xp.stack([g[ids.femur_geom, 0], g[ids.foot_geom, 0]]),
    )


def roll_pitch(torso_rot: Array, params: TerminationParams) -> Array:
    """[] bool: roll (about body x) or pitch (about body y) of torso_rot [3, 3] beyond
    the limits, rad (ZYX Euler angles)."""
    xp = namespace(torso_rot)
    roll = xp.arctan2(torso_rot[2, 1], torso_rot[2, 2])
    pitch = -xp.arcsin(clip(torso_rot[2, 0], -1.0, 1.0, xp))
    return (xp.abs(roll) > params.max_roll) | (xp.abs(pitch) > params.max_pitch)


def height(base_height: Array, params: TerminationParams) -> Array:
    """[] bool: torso centre height [] m below min_height."""
    return base_height < params.min_height


def box_lowest_z(pos: Array, rot: Array, half: Array) -> Array:
    """[] lowest corner z of a box at pos [3] with rotation rot [3, 3], half-extents [3], m."""
    xp = namespace(pos, rot, half)
    signs = xp.asarray([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    corners = pos + (signs * half) @ rot.T
    return xp.min(corners[:, 2])


def capsule_lowest_z(pos: Array, rot: Array, radius: Array, half_len: Array) -> Array:
    """[L] lowest surface z of capsules at pos [L, 3], rot [L, 3, 3] (axis = local z),
    radius [L], half-length [L], m."""
    return pos[..., 2] - namespace(pos).abs(rot[..., 2, 2]) * half_len - radius


def link_ground(p: Pose, s: Sizes, params: TerminationParams) -> Array:
    """[] bool: the torso box or any link capsule reaches below ground_margin."""
    xp = namespace(p.link_pos)
    torso_low = box_lowest_z(p.torso_geom_pos, p.torso_geom_rot, s.torso_half)
    link_low = capsule_lowest_z(p.link_pos, p.link_rot, s.link_radius, s.link_half_len)
    return (torso_low < params.ground_margin) | xp.any(link_low < params.ground_margin)


def segment_distance(p1: Array, q1: Array, p2: Array, q2: Array) -> Array:
    """Closest distance between segments [p1, q1] and [p2, q2]; points [..., 3] m."""
    xp = namespace(p1, q1, p2, q2)
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a = xp.sum(d1 * d1, -1)
    e = xp.sum(d2 * d2, -1)
    f = xp.sum(d2 * r, -1)
    c = xp.sum(d1 * r, -1)
    b = xp.sum(d1 * d2, -1)
    denom = xp.maximum(a * e - b * b, 1e-12)
    s = clip((b * f - c * e) / denom, 0.0, 1.0, xp)
    t = (b * s + f) / xp.maximum(e, 1e-12)
    t = clip(t, 0.0, 1.0, xp)
    s = clip((b * t - c) / xp.maximum(a, 1e-12), 0.0, 1.0, xp)
    diff = (p1 + d1 * s[..., None]) - (p2 + d2 * t[..., None])
    return xp.linalg.norm(diff, axis=-1)


def self_clearance(p: Pose, s: Sizes, params: TerminationParams) -> Array:
    """[] m: the smallest gap between two neighbouring legs' femur or shank segments, their
    radii plus ``self_collision_margin`` subtracted; below 0 they touch (``check``'s
    ``self_collision``)."""
    xp = namespace(p.knee, p.ankle, p.foot)
    segs = xp.stack(
        [xp.stack([p.knee, p.ankle], 1), xp.stack([p.ankle, p.foot], 1)], 1
    )  # [6, 2 segments, 2 ends, 3]
    a, b = NEIGHBOURS[:, 0], NEIGHBOURS[:, 1]
    sa = segs[a][:, :, None]  # [P, 2, 1, 2, 3]
    sb = segs[b][:, None, :]  # [P, 1, 2, 2, 3]
    dist = segment_distance(sa[..., 0, :], sa[..., 1, :], sb[..., 0, :], sb[..., 1, :])
    radii = s.segment_radii
    reach = radii[:, None] + radii[None, :] + params.self_collision_margin
    return xp.min(dist - reach)


def check_with_clearance(
    p: Pose, s: Sizes, params: TerminationParams
) -> tuple[dict[str, Array], Array]:
    """``check``'s conditions and the ``self_clearance`` gap [] m they were decided from
    (one segment-distance pass for both)."""
    gap = self_clearance(p, s, params)
    terms = {
        "roll_pitch": roll_pitch(p.torso_rot, params),
        "height": height(p.base_height, params),
        "link_ground": link_ground(p, s, params),
        "self_collision": gap < 0.0,
    }
    return terms, gap


def check(p: Pose, s: Sizes, params: TerminationParams) -> dict[str, Array]:
    """Every geometric condition, ``CONDITIONS`` order: name -> [] bool."""
    return check_with_clearance(p, s, params)[0]


def exploded(qpos: Array, qvel: Array, params: TerminationParams) -> Array:
    """[] bool: non-finite qpos / qvel, or any |qvel| >= max_qvel (rad/s or m/s)."""
    xp = namespace(qpos, qvel)
    qpos_ok = xp.all(xp.isfinite(qpos))
    qvel_ok = xp.all(xp.isfinite(qvel)) & xp.all(xp.abs(qvel) < params.max_qvel)
    return ~(qpos_ok & qvel_ok)
