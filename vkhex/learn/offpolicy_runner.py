"""The SAC / TD3 / DDPG backend of ``vkhex.learn.experiment.run``: config, resume, checkpoints."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
from brax.training.acme import running_statistics

from vkhex.learn import agents, experiment
from vkhex.learn.agents import offpolicy
from vkhex.sim import env as vkenv


def preset_names() -> tuple[str, ...]:
    return tuple(agents.PRESETS)


def agent_config_from_json(record: dict[str, Any]) -> agents.OffPolicyConfig:
    fields = {f.name: f for f in dataclasses.fields(agents.OffPolicyConfig)}
    values = {k: tuple(v) if isinstance(v, list) else v for k, v in record.items() if k in fields}
    return agents.OffPolicyConfig(**values)


def make_agent_config(ctx: experiment.RunContext, resume: dict | None) -> agents.OffPolicyConfig:
    a = ctx.args
    if resume is not None:
        cfg = agent_config_from_json(resume["agent"])
        overrides = dict(a.agent_overrides)
    else:
        cfg = agents.make_config(ctx.preset, a.algorithm)
        overrides = {"episode_length": int(ctx.env_config.episode_length), "seed": a.seed}
        overrides.update(a.agent_overrides)
    for name, value in (("num_envs", a.num_envs), ("num_timesteps", a.num_timesteps)):
        if value is not None:
            overrides[name] = value
    if a.eval_every is not None:
        overrides["eval_every"] = a.eval_every
    return dataclasses.replace(cfg, **overrides)


def policy_like(cfg: agents.OffPolicyConfig, obs_size: int, action_size: int) -> Any:
    """A pytree shaped like ``TrainState.policy_params`` for restoring."""
    nets = agents.networks_from_config(cfg, obs_size, action_size)
    actor, _ = nets.init(jax.random.PRNGKey(0))
    return (running_statistics.init_state(jax.numpy.zeros((obs_size,))), actor)


def _strip_buffer(state: offpolicy.TrainState) -> offpolicy.TrainState:
    return state.replace(buffer=None)


def train(ctx: experiment.RunContext) -> None:
    resume = experiment.read_config(ctx.resume_dir) if ctx.resume_dir else None
    cfg = make_agent_config(ctx, resume)
    env = vkenv.VkHexEnv(ctx.env_config)
    rand = env.randomization_fn
    with_buffer = ctx.args.checkpoint_buffer if resume is None else resume["checkpoint_buffer"]
    experiment.write_config(
        ctx.run_dir,
        {
            "algorithm": cfg.algorithm,
            "preset": ctx.preset,
            "checkpoint_buffer": with_buffer,
            "agent": dataclasses.asdict(cfg),
            "env": ctx.env_config.to_dict(),
        },
    )

    init_state = None
    if resume is not None:
        init_fn, _ = offpolicy.make_train(env, cfg, rand)
        like = jax.eval_shape(init_fn, jax.random.PRNGKey(cfg.seed))
        if with_buffer:
            step, init_state = ctx.checkpointer.restore("state", like)
        else:
            step, restored = ctx.checkpointer.restore("state", _strip_buffer(like))
            fresh = init_fn(jax.random.PRNGKey(cfg.seed))
            init_state = restored.replace(buffer=fresh.buffer)
        print(f"resumed from env step {step:,} ({ctx.resume_dir})", flush=True)

    spi = cfg.steps_per_iteration
    total = math.ceil(math.ceil(cfg.num_timesteps / spi) / max(1, cfg.eval_every // spi))
    total *= max(1, cfg.eval_every // spi) * spi
    start = int(init_state.env_steps) if init_state is not None else 0
    progress = ctx.progress_factory(total, start)
    # Every chunk is checkpointed, so Ctrl-C loses at most the chunk in flight.
    last = {"saved": -1}

    def progress_fn(step: int, metrics: dict[str, float]) -> None:
        ctx.logger.log(step, metrics)
        progress.update(step, metrics)

    # With a privileged critic the policy item keeps only the actor's normalizer entries,
    # so load_policy, export and deploy see the plain 17-D policy either way.
    _, actor_obs_size = agents.observation_sizes(env)

    def checkpoint_fn(step: int, state: offpolicy.TrainState) -> None:
        saved = state if with_buffer else _strip_buffer(state)
        policy = agents.actor_policy_params(state.policy_params, actor_obs_size)
        ctx.checkpointer.save(step, saved, policy)
        last["saved"] = step

    try:
        offpolicy.train(
            env,
            cfg,
            progress_fn=progress_fn,
            checkpoint_fn=checkpoint_fn,
            init_state=init_state,
            randomization_fn=rand,
        )
    except KeyboardInterrupt:
        progress.close()
        print(f"\ninterrupted: last checkpoint at env step {last['saved']:,}", flush=True)
        return
    progress.close()
