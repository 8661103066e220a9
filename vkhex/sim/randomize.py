"""Domain randomization of paper Table 3, in Brax's ``randomization_fn`` form.

``make_randomization_fn(mj_model, cfg)`` returns ``fn(sys, rng) -> (sys_v, in_axes)``
where ``rng: [num_envs, 2]`` and ``sys_v`` is the MJX model with a leading batch
axis on the randomized fields only (``in_axes`` marks them), which is what
``brax.envs.wrappers.training.wrap(..., randomization_fn=...)`` and Brax's
trainers expect (they call it as ``functools.partial(fn, rng=keys)``).

Table 3 (uniform), as vkhex reads it:
  * centre of mass: torso CoM offset in x, y, z by U(-2, 2) cm;
  * link mass 0.04-0.06 kg: the paper's links weigh 0.05 kg, so every leg body's
    mass moves by U(-0.01, +0.01) kg about its nominal (coxa and femur carry a
    servo each and are heavier, the offset is the same);
  * rotational inertia: every body's inertia scaled by U(0.8, 1.2);
  * joint max torque: each actuator's torque limit scaled by U(0.8, 1.2) (the env's
    controller reads the limit from ``sys.actuator_ctrlrange``);
  * friction: the sliding friction of the floor and the feet set to U(0.5, 1.2)
    (MuJoCo takes the max of the two geoms, so both get the same draw).
"""

from __future__ import annotations

import types
from collections.abc import Callable

import jax
import jax.numpy as jp
import ml_collections
import mujoco
from mujoco import mjx

from vkhex import constants


def default_config() -> ml_collections.ConfigDict:
    cfg = ml_collections.ConfigDict()
    cfg.enabled = True
    cfg.com_offset = 0.02  # m, Table 3
    cfg.link_mass_offset = 0.01  # kg, Table 3 "0.04-0.06 kg" about 0.05 kg
    cfg.inertia_scale = (0.8, 1.2)  # Table 3
    cfg.torque_scale = (0.8, 1.2)  # Table 3
    cfg.friction = (0.5, 1.2)  # Table 3
    return cfg


def _ids(mj_model: mujoco.MjModel, kind: mujoco.mjtObj, names: tuple[str, ...]) -> jax.Array:
    return jp.array([mujoco.mj_name2id(mj_model, kind, n) for n in names], dtype=jp.int32)


# The model fields a draw changes (and reads).
_FIELDS = (
    "body_ipos",
    "body_mass",
    "body_inertia",
    "actuator_ctrlrange",
    "actuator_forcerange",
    "geom_friction",
)


def make_randomization_fn(
    mj_model: mujoco.MjModel, cfg: ml_collections.ConfigDict
) -> Callable[[mjx.Model, jax.Array], tuple[mjx.Model, mjx.Model]]:
    """Builds the Table 3 randomizer for this model; ids are resolved here, once."""
    torso = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_BODY, constants.ROOT_BODY)
    leg_bodies = _ids(
        mj_model,
        mujoco.mjtObj.mjOBJ_BODY,
        tuple(f"{leg}_{link}" for leg in constants.LEGS for link in ("coxa", "femur", "tibia")),
    )
    friction_geoms = _ids(
        mj_model, mujoco.mjtObj.mjOBJ_GEOM, (constants.FLOOR_GEOM, *constants.FOOT_GEOMS)
    )
    nbody = mj_model.nbody
    nu = mj_model.nu

    def randomize_one(sys: dict[str, jax.Array], rng: jax.Array) -> tuple:
        sys = types.SimpleNamespace(**sys)
        k_com, k_mass, k_inertia, k_torque, k_fric = jax.random.split(rng, 5)
        ipos = sys.body_ipos.at[torso].add(
            jax.random.uniform(k_com, (3,), minval=-cfg.com_offset, maxval=cfg.com_offset)
        )
        mass = sys.body_mass.at[leg_bodies].add(
            jax.random.uniform(
                k_mass,
                leg_bodies.shape,
                minval=-cfg.link_mass_offset,
                maxval=cfg.link_mass_offset,
            )
        )
        lo, hi = cfg.inertia_scale
        inertia = sys.body_inertia * jax.random.uniform(k_inertia, (nbody, 1), minval=lo, maxval=hi)
        lo, hi = cfg.torque_scale
        torque_scale = jax.random.uniform(k_torque, (nu, 1), minval=lo, maxval=hi)
        ctrlrange = sys.actuator_ctrlrange * torque_scale
        forcerange = sys.actuator_forcerange * torque_scale
        lo, hi = cfg.friction
        mu = jax.random.uniform(k_fric, (), minval=lo, maxval=hi)
        friction = sys.geom_friction.at[friction_geoms, 0].set(mu)
        return ipos, mass, inertia, ctrlrange, forcerange, friction

    # One program for the whole batch's draws. Brax calls the randomizer eagerly, where
    # the vmapped draws ran op by op (measured, 2-core CPU, 4096 models, cold: 39 compiles
    # of single operations, 2.2 s; as one program 1.4 s, the draws bitwise the same).
    sample = jax.jit(jax.vmap(randomize_one, in_axes=(None, 0)))

    def randomize(sys: mjx.Model, rng: jax.Array) -> tuple[mjx.Model, mjx.Model]:
        base = {name: getattr(sys, name) for name in _FIELDS}
        ipos, mass, inertia, ctrlrange, forcerange, friction = sample(base, rng)
        fields = dict(
            body_ipos=ipos,
            body_mass=mass,
            body_inertia=inertia,
            actuator_ctrlrange=ctrlrange,
            actuator_forcerange=forcerange,
            geom_friction=friction,
        )
        sys_v = sys.tree_replace(fields)
        in_axes = jax.tree.map(lambda _: None, sys)
        in_axes = in_axes.tree_replace({k: 0 for k in fields})
        return sys_v, in_axes

    return randomize
