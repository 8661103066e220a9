"""Names and paths. No numbers that tune behaviour live here (those are config).

Frames and numbering (see docs/hierarchy.md):
  * Body frame {B}: origin at the body centre, x forward, y left, z up (MuJoCo /
    REP-103). The paper walks along its body y axis; vkhex walks along x.
  * Legs are numbered clockwise seen from above, starting at the right front:
    leg 1 = RF (the phase reference), 2 = RM, 3 = RR, 4 = LR, 5 = LM, 6 = LF.
    Tripod groups are then the odd legs {RF, RR, LM} and the even legs
    {RM, LR, LF}.
  * Each leg has a hip (yaw, about body z), a knee (pitch) and an ankle (pitch)
    hinge; joint order in qpos / actuators is leg-major:
    RF_hip, RF_knee, RF_ankle, RM_hip, ...
"""

from __future__ import annotations

import pathlib

LEGS: tuple[str, ...] = ("RF", "RM", "RR", "LR", "LM", "LF")
JOINTS_PER_LEG: tuple[str, ...] = ("hip", "knee", "ankle")
NUM_LEGS = len(LEGS)
NUM_JOINTS = NUM_LEGS * len(JOINTS_PER_LEG)

JOINT_NAMES: tuple[str, ...] = tuple(f"{leg}_{j}" for leg in LEGS for j in JOINTS_PER_LEG)
ACTUATOR_NAMES: tuple[str, ...] = JOINT_NAMES
HIP_BODIES: tuple[str, ...] = tuple(f"{leg}_coxa" for leg in LEGS)
FOOT_SITES: tuple[str, ...] = tuple(f"{leg}_foot" for leg in LEGS)
FOOT_GEOMS: tuple[str, ...] = tuple(f"{leg}_foot" for leg in LEGS)
# Capsules of the leg links; checked geometrically for ground and self contact.
LINK_GEOMS: tuple[str, ...] = tuple(
    f"{leg}_{link}" for leg in LEGS for link in ("coxa", "femur", "tibia")
)

ROOT_BODY = "torso"
ROOT_JOINT = "root"
BODY_GEOM = "torso"
FLOOR_GEOM = "floor"
IMU_SITE = "imu"

SENSOR_GYRO = "gyro"
SENSOR_VELOCIMETER = "local_linvel"
SENSOR_ACCELEROMETER = "accelerometer"
SENSOR_ORIENTATION = "orientation"
SENSOR_POSITION = "imu_pos"

ASSETS_DIR = pathlib.Path(__file__).resolve().parent.parent / "assets"
ROBOT_XML = ASSETS_DIR / "vkhex.xml"
SCENE_XML = ASSETS_DIR / "scene_flat.xml"
