"""Foot trajectory planner: improved-cycloid swing and sinusoidal support (paper eqs. 3-5).

Targets are offsets from each leg's nominal foothold, in the body frame (x
forward, y left, z up), with the horizontal part along the heading latched by
the gait planner (``vkhex.gait``):

* swing, τ ∈ [0, 1): ``xy = liftoff + (touchdown - liftoff) (τ - sin(2πτ)/(2π))``,
  ``z = h φ_z(τ)``, ``φ_z(τ) = sgn(1/2 - τ) (2 (τ - sin(4πτ)/(4π)) - 1) + 1``.
  This is SPEC §2's reading of eq. 4's ambiguous parentheses: it starts and ends
  at 0, peaks at 1 at τ = 1/2 and has zero vertical velocity and acceleration at
  both ends. At steady state ``liftoff = -touchdown`` and the swing is the paper's
  ``s (τ - sin(2πτ)/(2π))`` from -s/2 to +s/2; starting from the actual lift-off
  point keeps the target continuous when the step changes.
* support, τ ∈ [0, 1): ``xy = support``, the point the gait planner moves from
  +touchdown back at the support speed (under a constant command exactly
  ``touchdown (1 - 2τ)``, from +s/2 back to -s/2; see ``gait.GaitState``),
  ``z = -δ sin(πτ) - η δ sin(2πτ)`` (eq. 5, the "virtual depth").

``foot_offset`` is written for one leg; ``foot_offsets`` vmaps it over a gait state.
Time derivatives are exact (forward-mode through the same expressions) and use
the gait planner's nominal phase rate, which ignores offset slewing.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jp
import ml_collections
from flax import struct

from vkhex.robot import gait


def default_config() -> ml_collections.ConfigDict:
    """Foot trajectory config; δ and η are the paper's (Fig. 6)."""
    cfg = ml_collections.ConfigDict()
    # Step height h, m. Eq. 3 prints "h is the step length"; h scales the vertical
    # profile, so it is the step height. The paper gives no value: 0.06 m clears
    # small obstacles and stays well inside the leg's vertical reach.
    cfg.step_height = 0.06
    # Support "virtual depth" amplitude δ, m, and its second-harmonic ratio η.
    cfg.delta = 0.01
    cfg.eta = 0.5
    return cfg


@struct.dataclass
class TrajectoryParams:
    """Static foot trajectory parameters. step_height h, m; delta δ, m; eta η, 1."""

    step_height: float = struct.field(pytree_node=False)
    delta: float = struct.field(pytree_node=False)
    eta: float = struct.field(pytree_node=False)

    @classmethod
    def from_config(cls, cfg: ml_collections.ConfigDict) -> TrajectoryParams:
        return cls(step_height=float(cfg.step_height), delta=float(cfg.delta), eta=float(cfg.eta))


def swing_profile(tau: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Normalized swing profiles (eq. 4) at τ [...] ∈ [0, 1].

    Returns (horizontal [...] from 0 to 1, vertical [...] from 0 up to 1 at τ = 1/2
    and back to 0).
    """
    horizontal = tau - jp.sin(2.0 * math.pi * tau) / (2.0 * math.pi)
    u = 2.0 * (tau - jp.sin(4.0 * math.pi * tau) / (4.0 * math.pi)) - 1.0
    # u rises monotonically from -1 to 1 with u(1/2) = 0, so sgn(1/2 - τ) u = -|u|:
    # the same function as eq. 4 without a sgn(0) case at the apex.
    vertical = 1.0 - jp.abs(u)
    return horizontal, vertical


def support_profile(tau: jax.Array, params: TrajectoryParams) -> jax.Array:
    """Support height (eq. 5) at τ [...] ∈ [0, 1], m; 0 at both ends, negative between."""
    return -params.delta * jp.sin(math.pi * tau) - params.eta * params.delta * jp.sin(
        2.0 * math.pi * tau
    )


def foot_offset(
    phi: jax.Array,
    liftoff: jax.Array,
    touchdown: jax.Array,
    support: jax.Array,
    params: TrajectoryParams,
) -> jax.Array:
    """Target foot offset of one leg from its nominal foothold.

    phi: [] paper phase φ ∈ [0, 2) ([0, 1) swing, [1, 2) support).
    liftoff, touchdown, support: [2] body-frame xy offsets, m (see ``gait.GaitState``).
    Returns [3] body-frame offset, m.
    """
    swing = phi < 1.0
    tau = jp.where(swing, phi, phi - 1.0)
    horizontal, vertical = swing_profile(tau)
    xy_swing = liftoff + (touchdown - liftoff) * horizontal
    xy = jp.where(swing, xy_swing, support)
    z = jp.where(swing, params.step_height * vertical, support_profile(tau, params))
    return jp.concatenate([xy, z[None]])


def foot_velocity(
    phi: jax.Array,
    phi_rate: jax.Array,
    liftoff: jax.Array,
    touchdown: jax.Array,
    support: jax.Array,
    support_velocity: jax.Array,
    params: TrajectoryParams,
) -> jax.Array:
    """[3] body-frame foot target velocity, m/s, of one leg; phi_rate: [] dφ/dt, 1/s;
    support_velocity: [2] m/s, the support foot's horizontal velocity."""
    _, velocity = jax.jvp(
        lambda p: foot_offset(p, liftoff, touchdown, support, params), (phi,), (phi_rate,)
    )
    in_support = phi >= 1.0
    return velocity + jp.where(in_support, jp.append(support_velocity, 0.0), 0.0)


def foot_offsets(state: gait.GaitState, params: TrajectoryParams) -> jax.Array:
    """[NUM_LEGS, 3] body-frame target offsets from the nominal footholds, m."""
    return jax.vmap(foot_offset, in_axes=(0, 0, 0, 0, None))(
        gait.leg_phase(state), state.liftoff, state.touchdown, state.support, params
    )


def foot_velocities(
    state: gait.GaitState, gait_params: gait.GaitParams, params: TrajectoryParams
) -> jax.Array:
    """[NUM_LEGS, 3] body-frame target velocities, m/s, at the nominal clock rate."""
    return jax.vmap(foot_velocity, in_axes=(0, 0, 0, 0, 0, 0, None))(
        gait.leg_phase(state),
        gait.leg_phase_rate(state, gait_params),
        state.liftoff,
        state.touchdown,
        state.support,
        state.support_velocity,
        params,
    )
