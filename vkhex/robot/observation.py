"""The policy's observation (paper §3.3), built from named parts in the one layout.

``build`` concatenates the parts of a layout (``vkhex.layout.obs_layout``: the paper's 17-D
``OBS_LAYOUT``, optionally followed by the planner state ``PLANNER_LAYOUT``) in its order;
the MJX env (jax.numpy, noisy measurements of ``mjx.Data``), the deploy runtime (NumPy, the
robot's sensors) and so ``eval.sim2sim`` all call it, and the exporter records the same
layout in the bundle. ``body_linvel`` is the one conversion the measurements need: the free
joint's linear velocity is in the world frame, the observation's in the body frame.

Decision windows (env ``decision``): when the policy decides only every N ticks, its
measured parts (base_linvel, base_angvel, base_height) are the means of the N readings
since the last decision (``Window``); ``planner_parts`` gives the planner-state parts.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import NamedTuple

from vkhex import layout
from vkhex.robot import gait
from vkhex.robot.xp import Array, namespace, set_at

SLICES: dict[str, slice] = layout.slices(layout.OBS_LAYOUT)
NAMES: tuple[str, ...] = tuple(name for name, _ in layout.OBS_LAYOUT)


def build(
    parts: Mapping[str, Array], obs_layout: tuple[tuple[str, int], ...] = layout.OBS_LAYOUT
) -> Array:
    """[size] observation from ``{name: value}``, one entry per name of ``obs_layout``.

    Each value has the part's size ([size], or a scalar for a size-1 part); units and
    frames are in vkhex.layout. Raises ValueError on a missing or unknown part.
    """
    names = {name for name, _ in obs_layout}
    if set(parts) != names:
        raise ValueError(f"observation parts {sorted(parts)} != layout {sorted(names)}")
    xp = namespace(*parts.values())
    return xp.concatenate(
        [xp.reshape(xp.asarray(parts[name]), (size,)) for name, size in obs_layout]
    )


def planner_parts(state: gait.GaitState) -> dict[str, Array]:
    """The ``PLANNER_LAYOUT`` parts of one robot's gait state (units in vkhex.layout)."""
    xp = namespace(state.clock)
    angle = 2.0 * xp.pi * state.clock
    return {
        "gait_clock": xp.concatenate([xp.sin(angle), xp.cos(angle)]),
        "gait_duty": state.duty,
        "gait_touchdown": xp.reshape(state.touchdown, (-1,)),
        "gait_started": xp.asarray(state.started, state.clock.dtype),
    }


MEASURED: tuple[str, ...] = ("base_linvel", "base_angvel", "base_height")


class Window(NamedTuple):
    """Sums of the measured parts over a decision window. total: [7] (base_linvel [3],
    base_angvel [3], base_height [1] summed over the readings, in MEASURED order); count:
    [] readings summed."""

    total: Array
    count: Array


def window_start(xp) -> Window:
    """An empty window (no readings yet) on backend xp."""
    return Window(total=xp.zeros((7,)), count=xp.zeros(()))


def window_add(window: Window, reading: Mapping[str, Array], weight: Array | float = 1.0) -> Window:
    """The window with one more reading ``{name: value}`` of the MEASURED parts, counted
    ``weight`` times (0 leaves it out: the env's readings after a fall)."""
    xp = namespace(window.total, *reading.values())
    row = xp.concatenate([xp.reshape(xp.asarray(reading[n]), (-1,)) for n in MEASURED])
    return Window(total=window.total + weight * row, count=window.count + weight)


def window_mean(window: Window) -> dict[str, Array]:
    """``{name: mean}`` of the MEASURED parts over the window's readings (needs count >= 1)."""
    xp = namespace(window.total)
    mean = window.total / xp.maximum(window.count, 1.0)
    return {"base_linvel": mean[0:3], "base_angvel": mean[3:6], "base_height": mean[6:7]}


def part(obs: Array, name: str) -> Array:
    """[..., size] one named part of observations [..., size] (the parts of OBS_LAYOUT
    lead every layout, so their slices hold for all of them)."""
    return obs[..., SLICES[name]]


def with_part(obs: Array, name: str, value: Array) -> Array:
    """A copy of observations with one OBS_LAYOUT part replaced by value [..., size]."""
    return set_at(obs, (..., SLICES[name]), value)


def body_linvel(torso_rot: Array, world_linvel: Array) -> Array:
    """[3] body-frame linear velocity, m/s, from the world-frame free-joint velocity [3]
    and the torso rotation [3, 3] (body -> world)."""
    return torso_rot.T @ world_linvel
