"""SAC, TD3 and DDPG on vectorized Brax envs: the jitted training loop and driver.

Shape of the loop (purejaxrl / Brax): `make_train(env, config)` returns
`init_fn(rng) -> TrainState` and `train_chunk(state, num_iterations)`; one
iteration is

  1. one vectorized env step: `num_envs` transitions (x `action_repeat` physics
     steps), behaviour actions uniform in [-1, 1] while
     `env_steps < learning_starts`, then from the policy;
  2. insert the `num_envs` transitions into the replay buffer and update the
     observation statistics;
  3. once `env_steps >= learning_starts`: `grad_updates_per_step` gradient
     steps, each on its own uniform sample of `batch_size` transitions.

"Update frequency 1, gradient steps 1" of the paper's Table 2 (Stable-Baselines3
`train_freq=1, gradient_steps=1`) is this with `num_envs=1`: one gradient step
per env transition. With N parallel envs the whole vectorized step counts as one
step, so `grad_updates_per_step=1` gives one gradient step per N transitions
(`OffPolicyConfig.utd == 1/N`); `replay_ratio` says how often each stored
transition is replayed on average. `env_steps` counts transitions (all envs,
all action repeats), like Brax's `num_timesteps`.

Devices: the loop runs data-parallel over a mesh of `devices` (default all of
`jax.devices()`; see vkhex.learn.agents.parallel): env states and the replay ring are
split along the envs, parameters replicated, each gradient step is on the global
`batch_size` minibatch split along the batch. `num_envs` and `batch_size` are
global and must divide by the number of devices. One device is the mesh of one.

Replay: a ring of `buffer_size // num_envs` rows of one vectorized step each
(vkhex.learn.agents.replay.EnvRingState); a sample is a uniform row and an env drawn
stratified over the batch (`replay.env_ring_indices`).

Episode ends: a terminated transition has discount 0; a time-limit truncation
(`state.info['truncation']` from Brax's EpisodeWrapper) keeps discount 1 and
bootstraps from the true final observation, which `FinalObsAutoResetWrapper`
saves in `state.info['final_obs']` before the auto-reset replaces `obs`.
"""

import math
import time
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jp
import numpy as np
import optax
from brax.envs.base import Env, State
from brax.training.acme import running_statistics
from flax import struct

from vkhex.learn.agents import losses, parallel
from vkhex.learn.agents.config import OffPolicyConfig, networks_from_config
from vkhex.learn.agents.networks import (
    NormalizerParams,
    OffPolicyNetworks,
    Params,
    PolicyParams,
    actor_policy_params,
    make_inference_fn,
)
from vkhex.learn.agents.replay import (
    EnvRingState,
    Transition,
    env_ring_indices,
    env_ring_init,
    env_ring_insert,
)
from vkhex.learn.agents.wrappers import (
    RandomizationFn,
    decision_discount,
    observation_sizes,
    transition_from_step,
    wrap_env,
)

Metrics = dict[str, Any]


@struct.dataclass
class TrainState:
    """Everything needed to resume training exactly."""

    actor_params: Params
    critic_params: Params
    # The actor's Polyak average: TD3 / DDPG's target actor; SAC keeps it only with
    # cfg.deploy_average ({} otherwise), as the policy it deploys.
    target_actor_params: Params
    target_critic_params: Params
    log_alpha: jax.Array  # float32 []; fixed at log(alpha) when alpha is not tuned
    actor_opt_state: optax.OptState
    critic_opt_state: optax.OptState
    alpha_opt_state: optax.OptState
    normalizer: NormalizerParams
    buffer: EnvRingState  # leaves [buffer_size // num_envs, num_envs, ...]
    env_state: State
    explore_noise: jax.Array  # float32 [num_envs, A], last exploration noise (correlated)
    rng: jax.Array
    env_steps: jax.Array  # int32 [], env transitions collected (wraps past 2**31)
    update_steps: jax.Array  # int32 [], gradient steps taken

    @property
    def policy_params(self) -> PolicyParams:
        """(normalizer, online actor)."""
        return (self.normalizer, self.actor_params)

    def deployed_policy_params(self, average: bool) -> PolicyParams:
        """The policy evaluated, checkpointed and exported: (normalizer, the actor's Polyak
        average) with ``average`` (OffPolicyConfig.deploy_average), else ``policy_params``."""
        return (self.normalizer, self.target_actor_params) if average else self.policy_params


# Keys of the per-gradient-step metrics, and which update count each is averaged over.
_CRITIC_KEYS = ("losses/critic", "losses/alpha", "charts/alpha", "charts/q_mean")
_ACTOR_KEYS = ("losses/actor", "charts/entropy", "charts/search_improved")


def _zero_update_metrics() -> dict[str, jax.Array]:
    keys = (*_CRITIC_KEYS, *_ACTOR_KEYS, "critic_updates", "actor_updates")
    return {k: jp.zeros((), jp.float32) for k in keys}


def _apply_gradients(
    tx: optax.GradientTransformation, grads: Params, opt_state: optax.OptState, params: Params
) -> tuple[Params, optax.OptState]:
    updates, opt_state = tx.update(grads, opt_state, params)
    return optax.apply_updates(params, updates), opt_state


InitFn = Callable[[jax.Array], TrainState]
TrainChunkFn = Callable[[TrainState, int], tuple[TrainState, Metrics]]


class Trainer(NamedTuple):
    """What `make_trainer` builds: the jitted functions and where their state lives."""

    init_fn: InitFn
    train_chunk: TrainChunkFn
    mesh: jax.sharding.Mesh
    state_shardings: Any  # a TrainState of NamedShardings

    def shard(self, state: TrainState) -> TrainState:
        """`state` (e.g. restored from a checkpoint) placed as train_chunk takes it."""
        return jax.device_put(state, self.state_shardings)


def make_train(
    env: Env,
    config: OffPolicyConfig,
    randomization_fn: RandomizationFn | None = None,
    devices: Sequence[jax.Device] | None = None,
) -> tuple[InitFn, TrainChunkFn]:
    """Builds the jitted `init_fn(rng)` and `train_chunk(state, num_iterations)`.

    env: an unwrapped, unbatched Brax Env (obs [O], action [A] in [-1, 1]); an obs dict
    {"state", "privileged_state"} trains an asymmetric actor-critic (`PrivilegedObsWrapper`).
    devices: the mesh (default `jax.devices()`); see `make_trainer`.
    train_chunk runs `num_iterations` loop iterations (see module docstring) as
    one `lax.scan`; num_iterations is static (one compile per distinct value).
    Off CPU the input state's buffers are donated: use only the returned state.
    train_chunk takes the state as init_fn places it; a state committed
    elsewhere (e.g. restored) goes through `make_trainer(...).shard` first.
    Returned metrics are float32 scalars: `losses/*`, `charts/*`, and the chunk
    mean of every `state.metrics` entry of the env under its own name.
    """
    trainer = make_trainer(env, config, randomization_fn, devices)
    return trainer.init_fn, trainer.train_chunk


def check_periodic(entries: tuple[int, ...], env: Any) -> None:
    """Raises ValueError when an agent would wrap an action entry that the env does not
    read as an angle (its ``periodic_entries``; an env without that attribute has none)."""
    allowed = set(getattr(env, "periodic_entries", ()))
    if not set(entries) <= allowed:
        raise ValueError(
            f"periodic_entries {tuple(entries)}: the env's angle entries are {sorted(allowed)} "
            "(gait.periodic_entries; a 'waves' basis with offset_residual < 0.5 has two)"
        )


def make_trainer(
    env: Env,
    config: OffPolicyConfig,
    randomization_fn: RandomizationFn | None = None,
    devices: Sequence[jax.Device] | None = None,
) -> Trainer:
    """`make_train`'s functions with their mesh and state shardings.

    The chunk has no host callback, so JAX's persistent compilation cache keeps it (a
    function with one is compiled afresh by every process); live progress comes from
    ``train`` calling it in parts.
    Raises ValueError when num_envs or batch_size does not divide by len(devices).
    """
    cfg = config
    mesh = parallel.make_mesh(devices)
    num_devices = mesh.devices.size
    parallel.check_divisible(cfg.num_envs, cfg.batch_size, num_devices)
    train_env = parallel.wrap_env_sharded(
        env,
        cfg.num_envs,
        num_devices,
        cfg.episode_length,
        cfg.action_repeat,
        randomization_fn,
        key=jax.random.fold_in(jax.random.PRNGKey(cfg.seed), 1),
    )
    env_reset, env_step = parallel.sharded_env_fns(train_env, mesh)
    (obs_size, actor_obs_size), action_size = observation_sizes(env), env.action_size
    nets = networks_from_config(cfg, obs_size, action_size, actor_obs_size)
    check_periodic(cfg.periodic_entries, env)
    is_sac = cfg.algorithm == "sac"
    keeps_average = not is_sac or cfg.deploy_average
    rho = float(cfg.exploration_correlation)
    if not 0.0 <= rho < 1.0:
        raise ValueError(f"exploration_correlation must be in [0, 1), got {rho}")
    auto_alpha = is_sac and cfg.alpha is None
    loss_cfg = losses.LossConfig(
        gamma=decision_discount(cfg.discount, env),
        reward_scale=cfg.reward_scale,
        target_entropy=(
            -float(action_size) if cfg.target_entropy is None else float(cfg.target_entropy)
        ),
        target_noise=cfg.target_noise,
        target_noise_clip=cfg.target_noise_clip,
        search=cfg.actor_search,
        search_weight=cfg.actor_search_weight,
        search_std=cfg.actor_search_std,
    )
    actor_tx = optax.adam(cfg.actor_learning_rate)
    critic_tx = optax.adam(cfg.critic_learning_rate)
    alpha_tx = optax.adam(cfg.alpha_learning_rate)

    def init_fn(rng: jax.Array) -> TrainState:
        k_net, k_env, k_state = jax.random.split(rng, 3)
        actor_params, critic_params = nets.init(k_net)
        alpha0 = cfg.init_alpha if auto_alpha else (cfg.alpha if is_sac else 1.0)
        log_alpha = jp.asarray(math.log(alpha0), jp.float32)
        obs0 = jp.zeros((obs_size,), jp.float32)
        scalar = jp.zeros((), jp.float32)
        example = Transition(
            obs=obs0,
            action=jp.zeros((action_size,), jp.float32),
            reward=scalar,
            discount=scalar,
            next_obs=obs0,
            truncation=scalar,
        )
        return TrainState(
            actor_params=actor_params,
            critic_params=critic_params,
            target_actor_params=actor_params if keeps_average else {},
            target_critic_params=critic_params,
            log_alpha=log_alpha,
            actor_opt_state=actor_tx.init(actor_params),
            critic_opt_state=critic_tx.init(critic_params),
            alpha_opt_state=alpha_tx.init(log_alpha),
            normalizer=running_statistics.init_state(obs0),
            buffer=env_ring_init(example, cfg.buffer_size, cfg.num_envs),
            env_state=env_reset(jax.random.split(k_env, cfg.num_envs)),
            explore_noise=jax.random.normal(
                jax.random.fold_in(k_state, 1), (cfg.num_envs, action_size), jp.float32
            ),
            rng=k_state,
            env_steps=jp.zeros((), jp.int32),
            update_steps=jp.zeros((), jp.int32),
        )

    def sample(buffer: EnvRingState, key: jax.Array) -> Transition:
        row, env_index = env_ring_indices(key, buffer.size, cfg.batch_size, cfg.num_envs)
        return parallel.sharded_gather(mesh, buffer.data, row, env_index, cfg.num_envs)

    def sac_grad_step(ts: TrainState, key: jax.Array) -> tuple[TrainState, dict]:
        k_sample, k_alpha, k_critic, k_actor = jax.random.split(key, 4)
        batch = sample(ts.buffer, k_sample)
        # Critic and actor use the coefficient from before this step's alpha update (SB3).
        alpha = jp.exp(ts.log_alpha)
        log_alpha, alpha_opt_state = ts.log_alpha, ts.alpha_opt_state
        alpha_loss = jp.zeros((), jp.float32)
        if auto_alpha:
            alpha_loss, grad = jax.value_and_grad(losses.sac_alpha_loss)(
                ts.log_alpha, nets, loss_cfg, ts.actor_params, ts.normalizer, batch.obs, k_alpha
            )
            log_alpha, alpha_opt_state = _apply_gradients(
                alpha_tx, grad, alpha_opt_state, log_alpha
            )
        (critic_loss, c_aux), grad = jax.value_and_grad(losses.sac_critic_loss, has_aux=True)(
            ts.critic_params,
            nets,
            loss_cfg,
            ts.target_critic_params,
            ts.actor_params,
            ts.normalizer,
            alpha,
            batch,
            k_critic,
        )
        critic_params, critic_opt_state = _apply_gradients(
            critic_tx, grad, ts.critic_opt_state, ts.critic_params
        )
        (actor_loss, a_aux), grad = jax.value_and_grad(losses.sac_actor_loss, has_aux=True)(
            ts.actor_params,
            nets,
            critic_params,
            ts.normalizer,
            alpha,
            batch.obs,
            k_actor,
            cfg.actor_prior_weight,
            loss_cfg,
        )
        actor_params, actor_opt_state = _apply_gradients(
            actor_tx, grad, ts.actor_opt_state, ts.actor_params
        )
        # SAC has no target actor; with deploy_average the slot holds the deployed average.
        average = ts.target_actor_params
        if cfg.deploy_average:
            average = losses.polyak(average, actor_params, cfg.tau)
        ts = ts.replace(
            actor_params=actor_params,
            target_actor_params=average,
            critic_params=critic_params,
            target_critic_params=losses.polyak(ts.target_critic_params, critic_params, cfg.tau),
            log_alpha=log_alpha,
            actor_opt_state=actor_opt_state,
            critic_opt_state=critic_opt_state,
            alpha_opt_state=alpha_opt_state,
            update_steps=ts.update_steps + 1,
        )
        metrics = {
            "losses/critic": critic_loss,
            "losses/alpha": alpha_loss,
            "charts/alpha": alpha,
            "charts/q_mean": c_aux["q_mean"],
            "losses/actor": actor_loss,
            "charts/entropy": a_aux["entropy"],
            "charts/search_improved": a_aux["search_improved"],
            "critic_updates": jp.ones((), jp.float32),
            "actor_updates": jp.ones((), jp.float32),
        }
        return ts, metrics

    def td3_grad_step(ts: TrainState, key: jax.Array) -> tuple[TrainState, dict]:
        k_sample, k_critic = jax.random.split(key)
        batch = sample(ts.buffer, k_sample)
        (critic_loss, c_aux), grad = jax.value_and_grad(losses.td3_critic_loss, has_aux=True)(
            ts.critic_params,
            nets,
            loss_cfg,
            ts.target_critic_params,
            ts.target_actor_params,
            ts.normalizer,
            batch,
            k_critic,
        )
        critic_params, critic_opt_state = _apply_gradients(
            critic_tx, grad, ts.critic_opt_state, ts.critic_params
        )
        update_steps = ts.update_steps + 1

        def actor_update(ts: TrainState) -> tuple[TrainState, jax.Array]:
            actor_loss, grad = jax.value_and_grad(losses.deterministic_actor_loss)(
                ts.actor_params,
                nets,
                ts.critic_params,
                ts.normalizer,
                batch.obs,
                cfg.actor_prior_weight,
                loss_cfg,
                jax.random.fold_in(k_critic, 1),
            )
            actor_params, actor_opt_state = _apply_gradients(
                actor_tx, grad, ts.actor_opt_state, ts.actor_params
            )
            ts = ts.replace(
                actor_params=actor_params,
                actor_opt_state=actor_opt_state,
                target_actor_params=losses.polyak(ts.target_actor_params, actor_params, cfg.tau),
                target_critic_params=losses.polyak(
                    ts.target_critic_params, ts.critic_params, cfg.tau
                ),
            )
            return ts, actor_loss

        ts = ts.replace(
            critic_params=critic_params,
            critic_opt_state=critic_opt_state,
            update_steps=update_steps,
        )
        if cfg.policy_delay == 1:
            ts, actor_loss = actor_update(ts)
            did_actor = jp.ones((), jp.float32)
        else:
            did_actor = (update_steps % cfg.policy_delay == 0).astype(jp.float32)
            ts, actor_loss = jax.lax.cond(
                did_actor > 0, actor_update, lambda s: (s, jp.zeros((), jp.float32)), ts
            )
        metrics = {
            "losses/critic": critic_loss,
            "losses/alpha": jp.zeros((), jp.float32),
            "charts/alpha": jp.zeros((), jp.float32),
            "charts/q_mean": c_aux["q_mean"],
            "losses/actor": actor_loss * did_actor,
            "charts/entropy": jp.zeros((), jp.float32),
            "charts/search_improved": jp.zeros((), jp.float32),
            "critic_updates": jp.ones((), jp.float32),
            "actor_updates": did_actor,
        }
        return ts, metrics

    grad_step = sac_grad_step if is_sac else td3_grad_step

    def updates(ts: TrainState, key: jax.Array) -> tuple[TrainState, dict]:
        ts, metrics = jax.lax.scan(grad_step, ts, jax.random.split(key, cfg.grad_updates_per_step))
        return ts, jax.tree.map(jp.sum, metrics)

    def iteration(ts: TrainState, _: None) -> tuple[TrainState, dict]:
        rng, k_act, k_random, k_update = jax.random.split(ts.rng, 4)
        obs = ts.env_state.obs
        # eps' = rho eps + sqrt(1 - rho^2) z (config.exploration_correlation); rho = 0: z.
        eps = jax.random.normal(k_act, ts.explore_noise.shape, jp.float32)
        if rho:
            eps = rho * ts.explore_noise + math.sqrt(1.0 - rho * rho) * eps
        action = nets.explore_with(nets.actor_apply(ts.normalizer, ts.actor_params, obs), eps)
        random_action = jax.random.uniform(k_random, action.shape, minval=-1.0, maxval=1.0)
        action = jp.where(ts.env_steps < cfg.learning_starts, random_action, action)
        nstate = env_step(ts.env_state, action)
        transition = transition_from_step(obs, action, nstate)
        normalizer = ts.normalizer
        if cfg.normalize_observations:
            normalizer = running_statistics.update(normalizer, obs)
        ts = ts.replace(
            buffer=env_ring_insert(ts.buffer, transition),
            normalizer=normalizer,
            env_state=nstate,
            explore_noise=eps,
            rng=rng,
            env_steps=ts.env_steps + cfg.steps_per_iteration,
        )
        ts, update_metrics = jax.lax.cond(
            ts.env_steps >= cfg.learning_starts,
            updates,
            lambda s, _: (s, _zero_update_metrics()),
            ts,
            k_update,
        )
        done = nstate.done
        episode = nstate.info["episode_metrics"]
        metrics = {
            **update_metrics,
            **{k: jp.mean(v) for k, v in nstate.metrics.items()},
            "episodes": jp.sum(done),
            "episode_reward_sum": jp.sum(done * episode["sum_reward"]),
            "episode_length_sum": jp.sum(done * episode["length"]),
        }
        return ts, metrics

    def train_chunk(ts: TrainState, num_iterations: int) -> tuple[TrainState, Metrics]:
        ts, per_step = jax.lax.scan(iteration, ts, None, length=num_iterations)
        total = jax.tree.map(jp.sum, per_step)
        n_critic = jp.maximum(total["critic_updates"], 1.0)
        n_actor = jp.maximum(total["actor_updates"], 1.0)
        n_episodes = jp.maximum(total["episodes"], 1.0)
        metrics = {k: total[k] / n_critic for k in _CRITIC_KEYS}
        metrics.update({k: total[k] / n_actor for k in _ACTOR_KEYS})
        metrics.update({k: jp.mean(per_step[k]) for k in nstate_metric_keys})
        metrics["charts/critic_updates"] = total["critic_updates"]
        metrics["charts/actor_updates"] = total["actor_updates"]
        metrics["charts/episodes"] = total["episodes"]
        metrics["charts/episode_reward"] = total["episode_reward_sum"] / n_episodes
        metrics["charts/episode_length"] = total["episode_length_sum"] / n_episodes
        metrics["charts/buffer_size"] = ts.buffer.num_transitions.astype(jp.float32)
        return ts, metrics

    nstate_metric_keys = tuple(
        jax.eval_shape(
            lambda: env_reset(jax.random.split(jax.random.PRNGKey(0), cfg.num_envs))
        ).metrics.keys()
    )
    shardings = parallel.train_state_shardings(mesh, jax.eval_shape(init_fn, jax.random.PRNGKey(0)))
    rep = parallel.replicated(mesh)
    donate = () if jax.default_backend() == "cpu" else (0,)
    return Trainer(
        init_fn=jax.jit(init_fn, in_shardings=rep, out_shardings=shardings),
        train_chunk=jax.jit(
            train_chunk,
            static_argnums=1,
            donate_argnums=donate,
            in_shardings=(shardings,),
            out_shardings=(shardings, rep),
        ),
        mesh=mesh,
        state_shardings=shardings,
    )


def make_evaluator(
    env: Env,
    networks: OffPolicyNetworks,
    config: OffPolicyConfig,
    randomization_fn: RandomizationFn | None = None,
) -> Callable[[PolicyParams, jax.Array], Metrics]:
    """Jitted `evaluate(policy_params, key)`: one episode per eval env, deterministic policy.

    Returns `eval/episode_reward` (mean return), `eval/episode_reward_std`,
    `eval/episode_length` and `eval/episode_<k>` (episode sum of state.metrics[k]).
    """
    n = config.num_eval_envs
    eval_env = wrap_env(
        env,
        n,
        config.episode_length,
        config.action_repeat,
        randomization_fn,
        key=jax.random.fold_in(jax.random.PRNGKey(config.seed), 2),
    )

    def evaluate(params: PolicyParams, key: jax.Array) -> Metrics:
        normalizer, actor_params = params
        state = eval_env.reset(jax.random.split(key, n))

        def step(carry, _):
            state, active, ret, length, sums = carry
            action = networks.mode(networks.actor_apply(normalizer, actor_params, state.obs))
            state = eval_env.step(state, action)
            ret = ret + active * state.reward
            length = length + active * config.action_repeat
            sums = {k: sums[k] + active * state.metrics[k] for k in sums}
            active = active * (1.0 - state.done)
            return (state, active, ret, length, sums), None

        zeros = jp.zeros((n,), jp.float32)
        sums = {k: zeros for k in state.metrics}
        carry = (state, jp.ones((n,), jp.float32), zeros, zeros, sums)
        (_, _, ret, length, sums), _ = jax.lax.scan(
            step, carry, None, length=config.episode_length // config.action_repeat
        )
        metrics = {
            "eval/episode_reward": jp.mean(ret),
            "eval/episode_reward_std": jp.std(ret),
            "eval/episode_length": jp.mean(length),
        }
        metrics.update({f"eval/episode_{k}": jp.mean(v) for k, v in sums.items()})
        return metrics

    return jax.jit(evaluate)


def progress_parts(chunk: int, parts: int) -> int:
    """Iterations per call when a chunk of `chunk` iterations is run in about `parts`
    calls: the largest divisor of `chunk` that is at most `chunk / parts` (at least 1), so
    that every call has the same length and one compile serves them all."""
    target = max(1, chunk // max(1, parts))
    return max(d for d in range(1, target + 1) if chunk % d == 0)


def combine_parts(parts: Sequence[Metrics]) -> Metrics:
    """The metrics of one chunk from those of its equal-length parts (`train_chunk`'s
    outputs): update-averaged losses weighted by their update counts, episode averages by
    episodes, counts summed, the buffer size of the last part, per-iteration env
    metrics averaged. One part is returned as it is."""
    if len(parts) == 1:
        return parts[0]

    def total(key: str) -> float:
        return float(sum(np.asarray(p[key]) for p in parts))

    def weighted(key: str, weight: str) -> float:
        num = sum(np.asarray(p[key]) * np.asarray(p[weight]) for p in parts)
        return float(num / max(total(weight), 1.0))

    weights = {k: "charts/critic_updates" for k in _CRITIC_KEYS}
    weights.update({k: "charts/actor_updates" for k in _ACTOR_KEYS})
    weights["charts/episode_reward"] = weights["charts/episode_length"] = "charts/episodes"
    summed = ("charts/critic_updates", "charts/actor_updates", "charts/episodes")
    out: Metrics = {}
    for key in parts[0]:
        if key in weights:
            out[key] = weighted(key, weights[key])
        elif key in summed:
            out[key] = total(key)
        elif key == "charts/buffer_size":
            out[key] = float(np.asarray(parts[-1][key]))
        else:
            out[key] = float(np.mean([np.asarray(p[key]) for p in parts]))
    return out


def train(
    env: Env,
    config: OffPolicyConfig,
    progress_fn: Callable[[int, Metrics], None] | None = None,
    eval_env: Env | None = None,
    checkpoint_fn: Callable[[int, TrainState], None] | None = None,
    init_state: TrainState | None = None,
    randomization_fn: RandomizationFn | None = None,
    devices: Sequence[jax.Device] | None = None,
    on_step: Callable[[jax.Array], None] | None = None,
    on_steps_per_chunk: int = 25,
    should_stop: Callable[[], bool] | None = None,
) -> tuple[Callable[..., Any], PolicyParams, Metrics]:
    """Trains for config.num_timesteps env transitions; returns (make_policy, params, metrics).

    Runs chunks of `eval_every // steps_per_iteration` iterations, the total rounded
    up to whole chunks. After each chunk: evaluation (if num_eval_envs > 0),
    `progress_fn(env_steps, metrics)`, `checkpoint_fn(env_steps, state)`.
    `init_state` (e.g. a state given to checkpoint_fn) resumes from its env_steps.
    `params` is `(normalizer, actor_params)` for `make_policy(params, deterministic)`.
    devices: the mesh, default `jax.devices()` (see make_trainer).
    on_step: in-chunk progress, `on_step(env_steps)` about `on_steps_per_chunk` times a
    chunk: the chunk then runs as that many calls of the jitted `train_chunk`
    (`progress_parts`; one compile, the same results), each waited for before the next.
    should_stop: asked after each of those calls; True ends the chunk there (evaluation,
    progress_fn and checkpoint_fn follow as after a whole chunk) and returns: Ctrl-C then
    saves within one call rather than at the next chunk's end. A run resumed from such a
    state first runs the rest of that chunk, so later checkpoints keep their steps.
    """
    spi = config.steps_per_iteration
    chunk = max(1, config.eval_every // spi)
    part = chunk if on_step is None else progress_parts(chunk, on_steps_per_chunk)
    trainer = make_trainer(env, config, randomization_fn, devices)
    init_fn, train_chunk = trainer.init_fn, trainer.train_chunk
    obs_size, actor_obs_size = observation_sizes(env)
    nets = networks_from_config(config, obs_size, env.action_size, actor_obs_size)
    evaluate = None
    if config.num_eval_envs > 0:
        evaluate = make_evaluator(eval_env or env, nets, config, randomization_fn)
    eval_key = jax.random.fold_in(jax.random.PRNGKey(config.seed), 3)
    if init_state is not None:
        state = trainer.shard(init_state)
    else:
        state = init_fn(jax.random.PRNGKey(config.seed))

    total_iterations = math.ceil(math.ceil(config.num_timesteps / spi) / chunk) * chunk
    iteration = int(state.env_steps) // spi

    def run_eval(step: int) -> Metrics:
        if evaluate is None:
            return {}
        result = evaluate(
            state.deployed_policy_params(config.deploy_average),
            jax.random.fold_in(eval_key, step),
        )
        return {k: float(v) for k, v in jax.device_get(result).items()}

    metrics: Metrics = {}
    if iteration == 0 and evaluate is not None:
        metrics = run_eval(0)
        if progress_fn is not None:
            progress_fn(0, metrics)
    stopped = False
    while iteration < total_iterations and not stopped:
        t0 = time.perf_counter()
        parts = []
        # Up to the next chunk boundary (a whole chunk unless resumed from a stopped one).
        for _ in range(max(1, (chunk - iteration % chunk) // part)):
            state, part_metrics = train_chunk(state, part)
            parts.append(part_metrics)
            if on_step is not None:
                on_step(int(state.env_steps))  # waits for this part
            if should_stop is not None and should_stop():
                stopped = True
                break
        chunk_metrics = combine_parts(jax.device_get(parts))
        seconds = time.perf_counter() - t0
        iteration += len(parts) * part
        step = int(state.env_steps)
        metrics = {k: float(np.asarray(v)) for k, v in chunk_metrics.items()}
        metrics["charts/sps"] = len(parts) * part * spi / seconds
        metrics["charts/env_steps"] = float(step)
        metrics["charts/update_steps"] = float(state.update_steps)
        metrics.update(run_eval(step))
        if progress_fn is not None:
            progress_fn(step, metrics)
        if checkpoint_fn is not None:
            checkpoint_fn(step, state)
    deployed = state.deployed_policy_params(config.deploy_average)
    params = actor_policy_params(deployed, actor_obs_size)
    return make_inference_fn(nets), params, metrics
