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

from vkhex.learn.agents.networks import (
    NormalizerParams,
    OffPolicyNetworks,
    Params,
    periodic_mask,
    perturb,
    squash,
    wrap_unit,
)
from vkhex.learn.agents.replay import Transition


@dataclasses.dataclass(frozen=True)
class LossConfig:
    gamma: float
    reward_scale: float
    target_entropy: float
    target_noise: float  # TD3 target policy smoothing sigma; 0 for DDPG
    target_noise_clip: float
    # Greedy action search in the actor update (``search_penalty``): candidates per stage
    # (0 = off), the pull's weight in units of |Q|, the local stage's std.
    search: int = 0
    search_weight: float = 0.0
    search_std: float = 0.1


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


def search_candidates(key: jax.Array, mode: jax.Array, num: int) -> jax.Array:
    """First-stage candidates [B, num + 1, A]: the mode action [B, A] and ``num`` actions
    drawn uniformly on [-1, 1]^A per state (the whole action space: every gait)."""
    uniform = jax.random.uniform(key, (mode.shape[0], num, mode.shape[-1]), minval=-1.0)
    return jp.concatenate([mode[:, None, :], uniform], axis=1)


def greedy_action(
    q_fn: Any,
    key: jax.Array,
    mode: jax.Array,
    num: int,
    std: float,
    periodic: tuple[int, ...] = (),
) -> tuple[jax.Array, jax.Array]:
    """(best action [B, A], its Q minus the mode's [B]) among the mode, ``num`` uniform
    candidates and ``num`` perturbations (std ``std``, wrapped / clipped) of the best of
    those: a two-stage cross-entropy-style search of q_fn([B, K, A]) -> [B, K]."""
    k1, k2 = jax.random.split(key)
    first = search_candidates(k1, mode, num)
    q1 = q_fn(first)
    best1 = jp.take_along_axis(first, jp.argmax(q1, axis=1)[:, None, None], axis=1)
    noise = std * jax.random.normal(k2, (mode.shape[0], num, mode.shape[-1]))
    second = perturb(jp.broadcast_to(best1, noise.shape), noise, periodic)
    cand = jp.concatenate([first, second], axis=1)
    q = jp.concatenate([q1, q_fn(second)], axis=1)
    k = jp.argmax(q, axis=1)
    best = jp.take_along_axis(cand, k[:, None, None], axis=1)[:, 0]
    gain = jp.take_along_axis(q, k[:, None], axis=1)[:, 0] - q1[:, 0]
    return best, gain


def pull_to(pre: jax.Array, target: jax.Array, periodic: tuple[int, ...] = ()) -> jax.Array:
    """[B] mean over A of the squared distance, in the actor's own (pre-squash) units,
    from its outputs ``pre`` [B, A] to the action ``target`` [B, A]: atanh of the target
    (clipped at +-0.995) on tanh entries, where a pull on the action would vanish with
    tanh' at saturation; the short way round on periodic ones."""
    bounded = jp.square(pre - jp.arctanh(jp.clip(target, -0.995, 0.995)))
    if periodic:
        circle = jp.square(wrap_unit(squash(pre, periodic) - target))
        bounded = jp.where(periodic_mask(pre.shape[-1], periodic), circle, bounded)
    return jp.mean(bounded, axis=-1)


def search_penalty(
    nets: OffPolicyNetworks,
    critic_params: Params,
    normalizer: NormalizerParams,
    obs: jax.Array,
    pre: jax.Array,
    key: jax.Array,
    cfg: LossConfig,
) -> tuple[jax.Array, jax.Array]:
    """Greedy policy improvement over the whole action space (vkhex; QT-Opt's CEM actor,
    Kalashnikov et al. 2018, and the greedy actor-critic's percentile target, Neumann et
    al. 2023, used as a pull): where the critic's min-Q ranks a searched action
    (``greedy_action``) above the actor's mode, the actor is pulled toward it,
    w |Q| mean_B[gain > 0] ``pull_to``, |Q| gradient-stopped. The gradient of Q at the
    mode only climbs the mode's own hill; this moves the actor to another hill the critic
    already values more. Returns (loss, fraction of states improved)."""
    mode = squash(pre, nets.periodic_entries)
    obs_k = obs[:, None, :]

    def q_fn(actions: jax.Array) -> jax.Array:
        o = jp.broadcast_to(obs_k, actions.shape[:-1] + obs.shape[-1:])
        q = nets.critic_apply(normalizer, critic_params, o, actions)
        return jp.min(jax.lax.stop_gradient(q), axis=-1)

    best, gain = greedy_action(
        q_fn, key, jax.lax.stop_gradient(mode), cfg.search, cfg.search_std, nets.periodic_entries
    )
    improved = (gain > 0.0).astype(jp.float32)
    scale = jp.mean(jp.abs(q_fn(jax.lax.stop_gradient(mode)[:, None, :])))
    dist = pull_to(pre, jax.lax.stop_gradient(best), nets.periodic_entries)
    loss = cfg.search_weight * scale * jp.mean(improved * dist)
    return loss, jp.mean(improved)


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
    cfg: LossConfig | None = None,
) -> tuple[jax.Array, dict[str, Any]]:
    """prior_weight: ``prior_penalty`` on the mode action tanh(mean); 0 = plain SAC.
    cfg.search > 0: plus ``search_penalty`` on the Gaussian's mean."""
    out = nets.actor_apply(normalizer, actor_params, obs)
    action, log_prob = nets.sample(out, key)  # the key as before the search existed
    q = nets.critic_apply(normalizer, critic_params, obs, action)
    loss = sac_actor_objective(q, log_prob, alpha)
    if prior_weight:
        loss = loss + prior_penalty(q, nets.mode(out), prior_weight)
    aux = {"entropy": -jp.mean(log_prob), "search_improved": jp.zeros((), jp.float32)}
    if cfg is not None and cfg.search > 0:
        pre = nets.gaussian(out)[0]
        extra, aux["search_improved"] = search_penalty(
            nets, critic_params, normalizer, obs, pre, jax.random.fold_in(key, 1), cfg
        )
        loss = loss + extra
    return loss, aux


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
    cfg: LossConfig | None = None,
    key: jax.Array | None = None,
) -> jax.Array:
    """prior_weight: ``prior_penalty`` on the actor's action; 0 = plain TD3 / DDPG.
    cfg.search > 0 (with a key): plus ``search_penalty``."""
    out = nets.actor_apply(normalizer, actor_params, obs)
    action = nets.mode(out)
    q = nets.critic_apply(normalizer, critic_params, obs, action)
    loss = deterministic_actor_objective(q)
    if prior_weight:
        loss = loss + prior_penalty(q, action, prior_weight)
    if cfg is not None and cfg.search > 0 and key is not None:
        loss = loss + search_penalty(nets, critic_params, normalizer, obs, out, key, cfg)[0]
    return loss
