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

Why lambda matters (eq. 10 leaves it open): a fall ends the episode, after which
the return is 0. If a step alive can be worth less than 0, an agent that falls
early out-scores one that walks. Measured with vkhex's first lambda = 1 and the
cpu preset's tracking weights, a rhythmic tripod that tracks its command earned
-0.91 per step and one stepping in place -1.85, so at gamma = 0.99 living on was
worth about -90 and falling -10; neither PPO nor SAC learned to walk. With the
paper's weights the stepping robot is also below 0 (-0.25 per step: the CoT
term alone is -1.14). ``balance_lambda = None`` (the default, "auto") therefore
sets lambda to the largest penalty one step can carry (``penalty_bound``), so
that every step alive earns >= 0 whatever the scales; a number overrides it.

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
    # Eq. 10: lambda, alpha are unspecified in the paper. None ("auto"): lambda =
    # penalty_bound(cfg), so a step alive never earns less than 0 (module docstring);
    # a number (--env.reward.balance_lambda=1.0) fixes it.
    cfg.balance_lambda = None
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


PENALTY_TERMS: tuple[str, ...] = ("vel", "energy", "joint", "rp")


def penalty_bound(cfg: ml_collections.ConfigDict) -> float:
    """Largest total penalty one step can carry: sum_k |w_k| max(r_k).

    r_vel, r_rp <= 1, r_joint <= 2, r_energy <= cot_clip (as the env applies it).
    """
    upper = {"vel": 1.0, "energy": float(cfg.cot_clip), "joint": 2.0, "rp": 1.0}
    return float(sum(abs(cfg.scales[k]) * upper[k] for k in PENALTY_TERMS))


def balance_lambda(cfg: ml_collections.ConfigDict) -> float:
    """Eq. 10's lambda: the configured number, or ``penalty_bound`` when None (auto)."""
    if cfg.balance_lambda is None:
        return penalty_bound(cfg)
    return float(cfg.balance_lambda)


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
