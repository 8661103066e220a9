"""Foot trajectory planner: improved-cycloid swing and sinusoidal support (paper eqs. 3-5).

Targets are offsets from each leg's nominal foothold, in the body frame (x
forward, y left, z up), with the horizontal part along the heading latched by
the gait planner (``vkhex.robot.gait``):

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

``foot_offset`` broadcasts over any leading axes (legs, samples); ``foot_offsets`` applies
it to a gait state's six legs. Time derivatives are the exact derivatives of the same
profiles (tested against autodiff) at the gait planner's nominal phase rate, which ignores
offset slewing. NumPy and jax.numpy inputs alike (``vkhex.robot.xp``).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from vkhex.robot import gait
from vkhex.robot.xp import Array, namespace

if TYPE_CHECKING:
    import ml_collections


def default_config() -> ml_collections.ConfigDict:
    """Foot trajectory config; δ and η are the paper's (Fig. 6)."""
    import ml_collections

    cfg = ml_collections.ConfigDict()
    # Step height h, m. Eq. 3 prints "h is the step length"; h scales the vertical
    # profile, so it is the step height. The paper gives no value: 0.06 m clears
    # small obstacles and stays well inside the leg's vertical reach.
    cfg.step_height = 0.06
    # Support "virtual depth" amplitude δ, m, and its second-harmonic ratio η.
    cfg.delta = 0.01
    cfg.eta = 0.5
    return cfg


@dataclasses.dataclass(frozen=True)
class TrajectoryParams:
    """Static foot trajectory parameters. step_height h, m; delta δ, m; eta η, 1."""

    step_height: float
    delta: float
    eta: float

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any]) -> TrajectoryParams:
        """cfg: the env config's ``trajectory`` section."""
        return cls(
            step_height=float(cfg["step_height"]), delta=float(cfg["delta"]), eta=float(cfg["eta"])
        )


def swing_profile(tau: Array) -> tuple[Array, Array]:
    """Normalized swing profiles (eq. 4) at τ [...] ∈ [0, 1].

    Returns (horizontal [...] from 0 to 1, vertical [...] from 0 up to 1 at τ = 1/2
    and back to 0).
    """
    xp = namespace(tau)
    horizontal = tau - xp.sin(2.0 * math.pi * tau) / (2.0 * math.pi)
    u = 2.0 * (tau - xp.sin(4.0 * math.pi * tau) / (4.0 * math.pi)) - 1.0
    # u rises monotonically from -1 to 1 with u(1/2) = 0, so sgn(1/2 - τ) u = -|u|:
    # the same function as eq. 4 without a sgn(0) case at the apex.
    vertical = 1.0 - xp.abs(u)
    return horizontal, vertical


def swing_profile_rate(tau: Array) -> tuple[Array, Array]:
    """d/dτ of ``swing_profile`` at τ [...] ∈ [0, 1]: (horizontal [...], vertical [...])."""
    xp = namespace(tau)
    u = 2.0 * (tau - xp.sin(4.0 * math.pi * tau) / (4.0 * math.pi)) - 1.0
    horizontal = 1.0 - xp.cos(2.0 * math.pi * tau)
    vertical = -xp.sign(u) * 2.0 * (1.0 - xp.cos(4.0 * math.pi * tau))
    return horizontal, vertical


def support_profile(tau: Array, params: TrajectoryParams) -> Array:
    """Support height (eq. 5) at τ [...] ∈ [0, 1], m; 0 at both ends, negative between."""
    xp = namespace(tau)
    return -params.delta * xp.sin(math.pi * tau) - params.eta * params.delta * xp.sin(
        2.0 * math.pi * tau
    )


def support_profile_rate(tau: Array, params: TrajectoryParams) -> Array:
    """d/dτ of ``support_profile`` at τ [...], m."""
    xp = namespace(tau)
    return (
        -math.pi
        * params.delta
        * (xp.cos(math.pi * tau) + 2.0 * params.eta * xp.cos(2.0 * math.pi * tau))
    )


def foot_offset(
    phi: Array, liftoff: Array, touchdown: Array, support: Array, params: TrajectoryParams
) -> Array:
    """Target foot offset from the nominal foothold.

    phi: [...] paper phase φ ∈ [0, 2) ([0, 1) swing, [1, 2) support).
    liftoff, touchdown, support: [..., 2] body-frame xy offsets, m (see ``gait.GaitState``).
    Returns [..., 3] body-frame offset, m.
    """
    xp = namespace(phi, liftoff, touchdown, support)
    swing = phi < 1.0
    tau = xp.where(swing, phi, phi - 1.0)
    horizontal, vertical = swing_profile(tau)
    xy_swing = liftoff + (touchdown - liftoff) * horizontal[..., None]
    xy = xp.where(swing[..., None], xy_swing, support)
    z = xp.where(swing, params.step_height * vertical, support_profile(tau, params))
    return xp.concatenate([xy, z[..., None]], axis=-1)


def foot_velocity(
    phi: Array,
    phi_rate: Array,
    liftoff: Array,
    touchdown: Array,
    support_velocity: Array,
    params: TrajectoryParams,
) -> Array:
    """[..., 3] body-frame foot target velocity, m/s: the time derivative of ``foot_offset``
    at dφ/dt = phi_rate [...] 1/s, plus the support foot's horizontal motion,
    support_velocity [..., 2] m/s (liftoff, touchdown as there)."""
    xp = namespace(phi, phi_rate, liftoff, touchdown, support_velocity)
    swing = phi < 1.0
    tau = xp.where(swing, phi, phi - 1.0)
    d_horizontal, d_vertical = swing_profile_rate(tau)
    xy = xp.where(
        swing[..., None],
        (touchdown - liftoff) * (d_horizontal * phi_rate)[..., None],
        support_velocity,
    )
    z = phi_rate * xp.where(
        swing, params.step_height * d_vertical, support_profile_rate(tau, params)
    )
    return xp.concatenate([xy, z[..., None]], axis=-1)


def foot_offsets(state: gait.GaitState, params: TrajectoryParams) -> Array:
    """[NUM_LEGS, 3] body-frame target offsets from the nominal footholds, m; zero for a
    leg that still holds the standing start (``state.started`` False)."""
    offset = foot_offset(
        gait.leg_phase(state), state.liftoff, state.touchdown, state.support, params
    )
    return namespace(offset).where(state.started[:, None], offset, 0.0)


def foot_velocities(
    state: gait.GaitState, gait_params: gait.GaitParams, params: TrajectoryParams
) -> Array:
    """[NUM_LEGS, 3] body-frame target velocities, m/s, at the nominal clock rate; zero for
    a leg that still holds the standing start."""
    velocity = foot_velocity(
        gait.leg_phase(state),
        gait.leg_phase_rate(state, gait_params),
        state.liftoff,
        state.touchdown,
        state.support_velocity,
        params,
    )
    return namespace(velocity).where(state.started[:, None], velocity, 0.0)
