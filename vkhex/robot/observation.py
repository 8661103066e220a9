"""The policy's 17-D observation (paper §3.3), built from named parts in the one layout.

``build`` concatenates the parts of ``vkhex.layout.OBS_LAYOUT`` in its order; the MJX env
(jax.numpy, noisy measurements of ``mjx.Data``), the deploy runtime (NumPy, the robot's
sensors) and so ``eval.sim2sim`` all call it, and the exporter records the same layout in
the bundle. ``body_linvel`` is the one conversion the measurements need: the free joint's
linear velocity is in the world frame, the observation's in the body frame.
"""

from __future__ import annotations

from collections.abc import Mapping

from vkhex import layout
from vkhex.robot.xp import Array, namespace, set_at

SLICES: dict[str, slice] = layout.slices(layout.OBS_LAYOUT)
NAMES: tuple[str, ...] = tuple(name for name, _ in layout.OBS_LAYOUT)


def build(parts: Mapping[str, Array]) -> Array:
    """[OBS_SIZE] observation from ``{name: value}``, one entry per OBS_LAYOUT name.

    Each value has the part's size ([size], or a scalar for a size-1 part); units and
    frames are in vkhex.layout. Raises ValueError on a missing or unknown part.
    """
    if set(parts) != set(NAMES):
        raise ValueError(f"observation parts {sorted(parts)} != layout {sorted(NAMES)}")
    xp = namespace(*parts.values())
    return xp.concatenate(
        [xp.reshape(xp.asarray(parts[name]), (size,)) for name, size in layout.OBS_LAYOUT]
    )


def part(obs: Array, name: str) -> Array:
    """[..., size] one named part of observations [..., OBS_SIZE]."""
    return obs[..., SLICES[name]]


def with_part(obs: Array, name: str, value: Array) -> Array:
    """A copy of observations [..., OBS_SIZE] with one part replaced by value [..., size]."""
    return set_at(obs, (..., SLICES[name]), value)


def body_linvel(torso_rot: Array, world_linvel: Array) -> Array:
    """[3] body-frame linear velocity, m/s, from the world-frame free-joint velocity [3]
    and the torso rotation [3, 3] (body -> world)."""
    return torso_rot.T @ world_linvel
