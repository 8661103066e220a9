"""SAC, TD3 and DDPG losses.

Two layers: array functions (the formulas, each tested against NumPy) and
parameter functions that run the networks on a replay batch and call them;
the parameter functions are what `jax.value_and_grad` differentiates.
Shapes: B batch, A action dim, N number of critics.
"""

import dataclasses
from typing import Any

import jax
import jax.numpy as jp

from vkhex.learn.agents.networks import NormalizerParams, OffPolicyNetworks, Params, perturb
from vkhex.learn.agents.replay import Transition


@dataclasses.dataclass(frozen=True)
class LossConfig:
    gamma: float
    reward_scale: float
    target_entropy: float
    target_noise: float  # TD3 target policy smoothing sigma; 0 for DDPG
    target_noise_clip: float


def soft_target(
    reward: jax.Array,
    discount: jax.Array,
    next_q: jax.Array,
    next_log_prob: jax.Array,
    alpha: jax.Array,
    gamma: float,
    reward_scale: float = 1.0,
) -> jax.Array:
    """SAC soft Bellman target [B]: s*r + gamma*d*(min_i Q'_i - alpha*log pi).

    reward, discount, next_log_prob: [B]; next_q: [B, N] target critics at (s', a'~pi).
    """
    next_v = jp.min(next_q, axis=-1) - alpha * next_log_prob
    return reward_scale * reward + gamma * discount * next_v


def td_target(
    reward: jax.Array,
    discount: jax.Array,
    next_q: jax.Array,
    gamma: float,
    reward_scale: float = 1.0,
) -> jax.Array:
    """TD3/DDPG target [B]: s*r + gamma*d*min_i Q'_i (N=1 gives DDPG)."""
    return reward_scale * reward + gamma * discount * jp.min(next_q, axis=-1)


def critic_mse(q: jax.Array, target: jax.Array) -> jax.Array:
    """0.5 * sum_i mean_B (Q_i - y)^2; q: [B, N], target: [B] (gradient stopped)."""
    err = q - jax.lax.stop_gradient(target)[..., None]
    return 0.5 * jp.sum(jp.mean(err**2, axis=0))


def sac_actor_objective(q: jax.Array, log_prob: jax.Array, alpha: jax.Array) -> jax.Array:
    """mean_B(alpha*log pi - min_i Q_i); q: [B, N] at (s, a~pi), log_prob: [B]."""
    return jp.mean(alpha * log_prob - jp.min(q, axis=-1))


def alpha_objective(log_alpha: jax.Array, log_prob: jax.Array, target_entropy: float) -> jax.Array:
    """-log_alpha * mean_B(log pi + H_target): raises alpha when entropy < H_target."""
    return -log_alpha * jp.mean(jax.lax.stop_gradient(log_prob + target_entropy))


def deterministic_actor_objective(q: jax.Array) -> jax.Array:
    """-mean_B Q_1(s, mu(s)); q: [B, N], only the first critic drives the actor (TD3)."""
    return -jp.mean(q[..., 0])


def prior_penalty(q: jax.Array, action: jax.Array, weight: float) -> jax.Array:
    """weight * mean_B|min_i Q_i| * mean_{B,A} a^2 (Q's scale gradient-stopped).

    A pull of the deterministic action toward 0, i.e. toward the gait prior's gait
    under ``gait.offset_prior``/``gait.step_residual`` (a TD3+BC-style regulariser,
    Fujimoto & Gu 2021, with the zero action as the behaviour to stay near); scaled
    by |Q| so that the weight does not depend on the reward's scale. q: [B, N],
    action: [B, A] in [-1, 1].
    """
    scale = jax.lax.stop_gradient(jp.mean(jp.abs(jp.min(q, axis=-1))))
    return weight * scale * jp.mean(action**2)


def smoothed_target_action(
    action: jax.Array,
    noise: jax.Array,
    sigma: float,
    noise_clip: float,
    periodic: tuple[int, ...] = (),
) -> jax.Array:
    """TD3 target policy smoothing: clip(a + clip(sigma*eps, -c, c), -1, 1); [B, A]; on
    the ``periodic`` entries wrapped onto [-1, 1) instead of clipped."""
    return perturb(action, jp.clip(sigma * noise, -noise_clip, noise_clip), periodic)


def polyak(target: Params, online: Params, tau: float) -> Params:
    """(1 - tau) * target + tau * online, leafwise."""
    return jax.tree.map(lambda t, o: (1.0 - tau) * t + tau * o, target, online)


def sac_critic_loss(
    critic_params: Params,
    nets: OffPolicyNetworks,
    cfg: LossConfig,
    target_critic_params: Params,
    actor_params: Params,
    normalizer: NormalizerParams,
    alpha: jax.Array,
    batch: Transition,
    key: jax.Array,
) -> tuple[jax.Array, dict[str, Any]]:
    next_action, next_log_prob = nets.sample(
        nets.actor_apply(normalizer, actor_params, batch.next_obs), key
    )
    next_q = nets.critic_apply(normalizer, target_critic_params, batch.next_obs, next_action)
    y = soft_target(
        batch.reward, batch.discount, next_q, next_log_prob, alpha, cfg.gamma, cfg.reward_scale
    )
    q = nets.critic_apply(normalizer, critic_params, batch.obs, batch.action)
    return critic_mse(q, y), {"q_mean": jp.mean(q)}


def sac_actor_loss(
    actor_params: Params,
    nets: OffPolicyNetworks,
    critic_params: Params,
    normalizer: NormalizerParams,
    alpha: jax.Array,
    obs: jax.Array,
    key: jax.Array,
    prior_weight: float = 0.0,
) -> tuple[jax.Array, dict[str, Any]]:
    """prior_weight: ``prior_penalty`` on the mode action tanh(mean); 0 = plain SAC."""
    out = nets.actor_apply(normalizer, actor_params, obs)
    action, log_prob = nets.sample(out, key)
    q = nets.critic_apply(normalizer, critic_params, obs, action)
    loss = sac_actor_objective(q, log_prob, alpha)
    if prior_weight:
        loss = loss + prior_penalty(q, nets.mode(out), prior_weight)
    return loss, {"entropy": -jp.mean(log_prob)}


def sac_alpha_loss(
    log_alpha: jax.Array,
    nets: OffPolicyNetworks,
    cfg: LossConfig,
    actor_params: Params,
    normalizer: NormalizerParams,
    obs: jax.Array,
    key: jax.Array,
) -> jax.Array:
    _, log_prob = nets.sample(nets.actor_apply(normalizer, actor_params, obs), key)
    return alpha_objective(log_alpha, log_prob, cfg.target_entropy)


def td3_critic_loss(
    critic_params: Params,
    nets: OffPolicyNetworks,
    cfg: LossConfig,
    target_critic_params: Params,
    target_actor_params: Params,
    normalizer: NormalizerParams,
    batch: Transition,
    key: jax.Array,
) -> tuple[jax.Array, dict[str, Any]]:
    """TD3 critic (twin-min, smoothing); with one critic and target_noise 0 it is DDPG."""
    next_mode = nets.mode(nets.actor_apply(normalizer, target_actor_params, batch.next_obs))
    noise = jax.random.normal(key, next_mode.shape)
    next_action = smoothed_target_action(
        next_mode, noise, cfg.target_noise, cfg.target_noise_clip, nets.periodic_entries
    )
    next_q = nets.critic_apply(normalizer, target_critic_params, batch.next_obs, next_action)
    y = td_target(batch.reward, batch.discount, next_q, cfg.gamma, cfg.reward_scale)
    q = nets.critic_apply(normalizer, critic_params, batch.obs, batch.action)
    return critic_mse(q, y), {"q_mean": jp.mean(q)}


def deterministic_actor_loss(
    actor_params: Params,
    nets: OffPolicyNetworks,
    critic_params: Params,
    normalizer: NormalizerParams,
    obs: jax.Array,
    prior_weight: float = 0.0,
) -> jax.Array:
    """prior_weight: ``prior_penalty`` on the actor's action; 0 = plain TD3 / DDPG."""
    action = nets.mode(nets.actor_apply(normalizer, actor_params, obs))
    q = nets.critic_apply(normalizer, critic_params, obs, action)
    loss = deterministic_actor_objective(q)
    if prior_weight:
        loss = loss + prior_penalty(q, action, prior_weight)
    return loss
