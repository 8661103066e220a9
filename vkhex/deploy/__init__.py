"""The robot runtime (NumPy only: no JAX, Flax, Brax or MuJoCo imports).

``Controller`` runs the policy (``NumpyPolicy`` or ``OnnxPolicy``, from a deploy bundle
written by ``python -m train.export``) at 100 Hz and the stages of ``vkhex.robot`` (gait
planner, foot trajectories, IK, joint controller; the same code the MJX env trains with)
at the physics rate. See docs/deploy.md.

    controller.py  Controller: the 100 Hz / 500 Hz clocking, sensors in, joint commands out
    faults.py      checks of every input (held at the last good value, counted), the fault
                   flag and counters a watchdog reads (Controller.faults)
    policy.py      the deploy bundle (.npz), the NumPy MLP and the ONNX Runtime policy
"""

from vkhex.deploy.controller import Controller, JointCommand, Sensors
from vkhex.deploy.faults import SensorLimits
from vkhex.deploy.policy import Bundle, NumpyPolicy, OnnxPolicy, load_bundle
from vkhex.robot.kinematics import LegGeometry

__all__ = [
    "Bundle",
    "Controller",
    "JointCommand",
    "LegGeometry",
    "NumpyPolicy",
    "OnnxPolicy",
    "SensorLimits",
    "Sensors",
    "load_bundle",
]
