"""vkhex.robot: the stack below the policy, written once for both backends.

NumPy float64 on the robot (``vkhex.deploy``, ``eval.sim2sim``) and jax.numpy float32 inside
the jitted MJX env (``vkhex.sim.env``) run these same functions; each takes its array
namespace from its inputs (``xp``), so nothing here imports JAX, Flax, Brax or MJX.

    gait.py          phase clock, lift-off latching, offset slew, action <-> command, rhythmic gaits
    trajectory.py    improved-cycloid swing, "virtual depth" support, their exact velocities
    kinematics.py    leg FK / IK / Jacobian, stance and footholds (LegGeometry)
    control.py       integral sliding-mode control and the PD baseline
    hierarchy.py     the composition: action -> gait command, one physics-rate substep
    observation.py   the 17-D observation from named parts (vkhex.layout.OBS_LAYOUT)
    terminations.py  roll/pitch, height, link-ground, self-collision, exploded physics
    xp.py            the backend helper: the only code that differs between NumPy and JAX
    mjcf.py          geometry and ids read from the MJCF by name (mujoco; not on the runtime path)
"""
