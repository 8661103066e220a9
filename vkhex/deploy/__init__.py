"""NumPy-only runtime of the exported hierarchy (no JAX, Flax, Brax or MuJoCo imports).

``Controller`` runs the policy (``NumpyPolicy`` or ``OnnxPolicy``, from a deploy bundle
written by ``python -m train.export``) at 100 Hz and the gait planner, foot
trajectories, IK and joint controller at the physics rate. See docs/deploy.md.
"""

from vkhex.deploy.controller import Controller, JointCommand, Sensors
from vkhex.deploy.kinematics import LegGeometry
from vkhex.deploy.policy import Bundle, NumpyPolicy, OnnxPolicy, load_bundle

__all__ = [
    "Bundle",
    "Controller",
    "JointCommand",
    "LegGeometry",
    "NumpyPolicy",
    "OnnxPolicy",
    "Sensors",
    "load_bundle",
]
