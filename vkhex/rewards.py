"""Reward terms of paper eq. 15, as pure functions.

    r = r_balance + w1 r_vel + w2 r_energy + w3 r_joint + w4 r_rp

Sign convention (SPEC §3): the printed eqs. 11, 13 and 14 are exponentials that
are largest at ZERO error, yet carry negative weights w1..w4, so as printed they
would punish good behaviour. vkhex keeps the paper's weights and makes every
penalty term zero at perfect behaviour and growing with the error:

    r_vel    = 1 - exp(-k_vel ||v_cmd - v||^2)                      (eq. 11)
    r_energy = sum_i |tau_i omega_i| / (m g max(|v|, v_guard))      (eq. 12, CoT)
    r_joint  = 2 - exp(-p ||dq||^2) - exp(-q ||dqd||^2)             (eq. 13)
    r_rp     = 1 - exp(-beta ||omega_base||^2)                      (eq. 14)
    r_balance = lambda while alive, -alpha lambda on the step that falls (eq. 10)

Each term is returned separately so the env can log ``reward/<name>``; the
weights are the config's ``reward.scales`` and the keys of ``TERMS`` must equal
them (a test asserts this).
"""

from __future__ import annotations

import jax
import jax.numpy as jp
import ml_collections

TERMS: tuple[str, ...] = ("balance", "vel", "energy", "joint", "rp")


def default_config() -> ml_collections.ConfigDict:
    """Paper Table 2 weights and coefficients; lambda/alpha/guards are vkhex's."""
    cfg = ml_collections.ConfigDict()
    cfg.scales = ml_collections.ConfigDict(
        dict(balance=1.0, vel=-0.1, energy=-0.3, joint=-0.1, rp=-0.35)
    )
    # Eq. 10: lambda, alpha are unspecified in the paper.
    cfg.balance_lambda = 1.0
    cfg.fall_alpha = 10.0
    # Eq. 11 has no coefficient (k = 1); kept as the paper's default.
    cfg.vel_k = 1.0
    # Eq. 13 p = q = 1.5 (printed "m, n"), eq. 14 beta = 2 (printed "omega").
    cfg.joint_p = 1.5
    cfg.joint_q = 1.5
    cfg.rp_beta = 2.0
    # CoT divides by |v|; below this speed the denominator is held (m/s) so a
    # standing robot is not punished without bound (SPEC §3).
    cfg.cot_speed_guard = 0.1
    # Per-step cap on the CoT term so one violent step cannot dominate a batch.
    cfg.cot_clip = 10.0
    return cfg


def balance(fell: jax.Array, lam: float, alpha: float) -> jax.Array:
    """Eq. 10. fell: [] bool."""
    return jp.where(fell, -alpha * lam, lam)


def velocity(v_cmd: jax.Array, v: jax.Array, k: float) -> jax.Array:
    """Eq. 11 as a penalty. v_cmd, v: [3] body frame, m/s."""
    return 1.0 - jp.exp(-k * jp.sum(jp.square(v_cmd - v)))


def cost_of_transport(
    mech_power: jax.Array, mass: jax.Array, speed: jax.Array, gravity: float, guard: float
) -> jax.Array:
    """Eq. 12. mech_power: [] sum_i |tau_i omega_i| in W; speed: [] m/s."""
    return mech_power / (mass * gravity * jp.maximum(speed, guard))


def joint_tracking(dq: jax.Array, dqd: jax.Array, p: float, q: float) -> jax.Array:
    """Eq. 13 as a penalty. dq: [18] rad, dqd: [18] rad/s tracking errors."""
    return 2.0 - jp.exp(-p * jp.sum(jp.square(dq))) - jp.exp(-q * jp.sum(jp.square(dqd)))


def roll_pitch(omega_base: jax.Array, beta: float) -> jax.Array:
    """Eq. 14 as a penalty. omega_base: [3] body angular velocity, rad/s."""
    return 1.0 - jp.exp(-beta * jp.sum(jp.square(omega_base)))


def total(terms: dict[str, jax.Array], scales: ml_collections.ConfigDict) -> jax.Array:
    """Eq. 15: the weighted sum of the terms."""
    return sum(scales[name] * terms[name] for name in TERMS)
