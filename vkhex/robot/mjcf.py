"""What the robot stages read from the MJCF model, resolved by name once.

``leg_geometry(mj_model)`` reads and checks the leg geometry (``kinematics.LegGeometry``)
against the leg model of ``vkhex.robot.kinematics``; ``termination_ids`` and ``joint_ids``
resolve the addresses that the env and ``eval.sim2sim`` read. Imports ``mujoco`` (not MJX,
not JAX); the deploy runtime never imports this module: its geometry comes from the bundle,
which the exporter writes from ``leg_geometry``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import mujoco
import numpy as np

from vkhex import constants
from vkhex.robot.kinematics import LegGeometry
from vkhex.robot.terminations import TerminationIds

# Tolerance for the structural checks on the XML (m, rad, unit vectors).
_XML_TOL = 1e-9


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


def leg_geometry(mj_model: mujoco.MjModel) -> LegGeometry:
    """Reads the geometry by name (float64) and checks it matches the leg model."""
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
    return LegGeometry(
        hip_pos=np.stack(hip_pos).astype(np.float64),
        hip_yaw=np.asarray(hip_yaw, np.float64),
        l1=float(l1),
        l2=float(l2),
        l3=float(l3),
        q_min=_same_for_all_legs(q_lo, "lower joint limits"),
        q_max=_same_for_all_legs(q_hi, "upper joint limits"),
        foot_radius=float(_same_for_all_legs(radius, "foot radius")),
    )


def load_geometry() -> LegGeometry:
    """LegGeometry of constants.ROBOT_XML."""
    return leg_geometry(mujoco.MjModel.from_xml_path(str(constants.ROBOT_XML)))


def _ids(m: mujoco.MjModel, kind: mujoco.mjtObj, names: Sequence[str]) -> np.ndarray:
    out = np.array([mujoco.mj_name2id(m, kind, n) for n in names], np.int32)
    missing = [n for n, i in zip(names, out, strict=True) if i < 0]
    if missing:
        raise ValueError(f"missing names in the model: {missing}")
    return out


def termination_ids(m: mujoco.MjModel) -> TerminationIds:
    """The addresses ``vkhex.robot.terminations.pose`` / ``sizes`` read."""
    body, geom = mujoco.mjtObj.mjOBJ_BODY, mujoco.mjtObj.mjOBJ_GEOM
    return TerminationIds(
        root_qadr=int(m.joint(constants.ROOT_JOINT).qposadr[0]),
        torso=int(_ids(m, body, (constants.ROOT_BODY,))[0]),
        torso_geom=int(_ids(m, geom, (constants.BODY_GEOM,))[0]),
        link_geoms=_ids(m, geom, constants.LINK_GEOMS),
        foot_sites=_ids(m, mujoco.mjtObj.mjOBJ_SITE, constants.FOOT_SITES),
        femur_bodies=_ids(m, body, tuple(f"{leg}_femur" for leg in constants.LEGS)),
        tibia_bodies=_ids(m, body, tuple(f"{leg}_tibia" for leg in constants.LEGS)),
        femur_geom=int(_ids(m, geom, (f"{constants.LEGS[0]}_femur",))[0]),
        foot_geom=int(_ids(m, geom, (constants.FOOT_GEOMS[0],))[0]),
    )


@dataclasses.dataclass(frozen=True)
class JointIds:
    """qadr, vadr: [18] qpos / qvel addresses and act: [18] actuator ids, JOINT_NAMES
    order; root_qadr, root_vadr: the free joint's addresses; torso: body id."""

    qadr: np.ndarray
    vadr: np.ndarray
    act: np.ndarray
    root_qadr: int
    root_vadr: int
    torso: int


def joint_ids(m: mujoco.MjModel) -> JointIds:
    joints = _ids(m, mujoco.mjtObj.mjOBJ_JOINT, constants.JOINT_NAMES)
    root = m.joint(constants.ROOT_JOINT)
    return JointIds(
        qadr=m.jnt_qposadr[joints].astype(np.int32),
        vadr=m.jnt_dofadr[joints].astype(np.int32),
        act=_ids(m, mujoco.mjtObj.mjOBJ_ACTUATOR, constants.ACTUATOR_NAMES),
        root_qadr=int(root.qposadr[0]),
        root_vadr=int(root.dofadr[0]),
        torso=int(_ids(m, mujoco.mjtObj.mjOBJ_BODY, (constants.ROOT_BODY,))[0]),
    )
