"""NumPy leg kinematics: FK and the clamped closed-form knee-up IK.

Port of ``vkhex.kinematics`` (frames, conventions and the IK derivation are in its
docstring). The geometry is a plain dataclass built from a dict (written by the
exporter from the MJCF), so nothing here needs MuJoCo.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Mapping
from typing import Any

import numpy as np

from vkhex.constants import JOINTS_PER_LEG, NUM_JOINTS, NUM_LEGS

_EPS_SQ = 1e-12  # m^2; same floor as vkhex.kinematics


@dataclasses.dataclass(frozen=True)
class LegGeometry:
    """hip_pos [6, 3] m and hip_yaw [6] rad in the torso frame; l1, l2, l3 m;
    q_min, q_max [3] rad (hip, knee, ankle); foot_radius m."""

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
        return cls(
            hip_pos=np.asarray(d["hip_pos"], np.float64).reshape(NUM_LEGS, 3),
            hip_yaw=np.asarray(d["hip_yaw"], np.float64).reshape(NUM_LEGS),
            l1=float(d["l1"]),
            l2=float(d["l2"]),
            l3=float(d["l3"]),
            q_min=np.asarray(d["q_min"], np.float64).reshape(3),
            q_max=np.asarray(d["q_max"], np.float64).reshape(3),
            foot_radius=float(d["foot_radius"]),
        )

    @functools.cached_property
    def reach_limits(self) -> tuple[float, float]:
        """Inner and outer radius (m) of the knee-up workspace annulus about the knee."""
        return _reach_limits(self)

    def to_dict(self) -> dict[str, Any]:
        return {
            f.name: np.asarray(getattr(self, f.name)).tolist() for f in dataclasses.fields(self)
        }


def leg_fk(q: np.ndarray, geom: LegGeometry) -> np.ndarray:
    """q [..., 3] rad -> foot [..., 3] in the hip frame, m."""
    q1, q2, q3 = q[..., 0], q[..., 1], q[..., 2]
    rho = geom.l1 + geom.l2 * np.cos(q2) + geom.l3 * np.cos(q2 + q3)
    z = geom.l2 * np.sin(q2) + geom.l3 * np.sin(q2 + q3)
    return np.stack([rho * np.cos(q1), rho * np.sin(q1), z], axis=-1)


def _clip(x: np.ndarray, lo, hi) -> np.ndarray:
    """np.clip without its dispatch overhead (a few us per call on [18] arrays)."""
    return np.minimum(np.maximum(x, lo), hi)


def _safe_sqrt(x: np.ndarray) -> np.ndarray:
    return np.sqrt(np.maximum(x, _EPS_SQ))


def _reach_limits(geom: LegGeometry) -> tuple[float, float]:
    def reach(q3: float) -> float:
        sq = geom.l2**2 + geom.l3**2 + 2.0 * geom.l2 * geom.l3 * np.cos(q3)
        return float(np.sqrt(max(sq, _EPS_SQ)))

    folded = min(max(float(geom.q_min[2]), -np.pi), 0.0)
    opened = min(max(float(geom.q_max[2]), -np.pi), 0.0)
    return reach(folded), reach(opened)


def leg_ik(p: np.ndarray, geom: LegGeometry) -> np.ndarray:
    """Foot target p [..., 3] hip frame, m -> q [..., 3] rad within [q_min, q_max]."""
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    on_axis = x * x + y * y < _EPS_SQ
    q1 = np.arctan2(np.where(on_axis, 0.0, y), np.where(on_axis, 1.0, x))
    q1 = _clip(q1, geom.q_min[0], geom.q_max[0])
    rho = x * np.cos(q1) + y * np.sin(q1)

    d1 = rho - geom.l1
    at_knee = d1 * d1 + z * z < _EPS_SQ
    d1 = np.where(at_knee, 0.0, d1)
    z = np.where(at_knee, -1.0, z)
    dist = np.sqrt(d1 * d1 + z * z)
    d_min, d_max = geom.reach_limits
    reach = _clip(dist, d_min, d_max)
    d1, z = d1 * (reach / dist), z * (reach / dist)

    outer, inner = geom.l2 + geom.l3, abs(geom.l2 - geom.l3)
    bend = 2.0 * np.arctan2(
        _safe_sqrt((outer - reach) * (outer + reach)),
        _safe_sqrt((reach - inner) * (reach + inner)),
    )
    q2 = np.arctan2(z, d1) + np.arctan2(geom.l3 * np.sin(bend), geom.l2 + geom.l3 * np.cos(bend))
    q2 = np.where(q2 > np.pi, q2 - 2.0 * np.pi, q2)
    q2 = _clip(q2, geom.q_min[1], geom.q_max[1])
    q3 = _clip(-bend, geom.q_min[2], geom.q_max[2])
    return np.stack([q1, q2, q3], axis=-1)


def body_to_hip(p: np.ndarray, geom: LegGeometry) -> np.ndarray:
    """[..., 6, 3] body-frame points, one per leg -> each leg's hip frame (m)."""
    d = p - geom.hip_pos
    c, s = np.cos(geom.hip_yaw), np.sin(geom.hip_yaw)
    return np.stack([c * d[..., 0] + s * d[..., 1], c * d[..., 1] - s * d[..., 0], d[..., 2]], -1)


def hip_to_body(p: np.ndarray, geom: LegGeometry) -> np.ndarray:
    """[..., 6, 3] hip-frame points, one per leg -> body frame (m)."""
    c, s = np.cos(geom.hip_yaw), np.sin(geom.hip_yaw)
    rot = np.stack([c * p[..., 0] - s * p[..., 1], s * p[..., 0] + c * p[..., 1], p[..., 2]], -1)
    return rot + geom.hip_pos


def fk_body(q: np.ndarray, geom: LegGeometry) -> np.ndarray:
    """q [..., 18] rad (JOINT_NAMES order) -> feet [..., 6, 3] torso frame, m."""
    legs = q.reshape(q.shape[:-1] + (NUM_LEGS, len(JOINTS_PER_LEG)))
    return hip_to_body(leg_fk(legs, geom), geom)


def ik_body(feet: np.ndarray, geom: LegGeometry) -> np.ndarray:
    """feet [..., 6, 3] torso frame, m -> q [..., 18] rad (JOINT_NAMES order)."""
    q = leg_ik(body_to_hip(feet, geom), geom)
    return q.reshape(q.shape[:-2] + (NUM_JOINTS,))


def stance_joint_angles(cfg: Mapping[str, Any]) -> np.ndarray:
    """[18] standing joint angles, rad; cfg: the ``kinematics`` section of the env config."""
    leg = np.array([cfg["stance_hip"], cfg["stance_knee"], cfg["stance_ankle"]], np.float64)
    return np.tile(leg, NUM_LEGS)


def nominal_footholds(cfg: Mapping[str, Any], geom: LegGeometry) -> np.ndarray:
    """[6, 3] feet of the standing pose in the torso frame, m."""
    return fk_body(stance_joint_angles(cfg), geom)


def stance_height(cfg: Mapping[str, Any], geom: LegGeometry) -> float:
    """Torso-origin height above flat ground in the standing pose, m."""
    return float(-np.mean(nominal_footholds(cfg, geom)[:, 2]) + geom.foot_radius)
