"""The SAC / TD3 / DDPG backend of ``vkhex.learn.experiment.run``: config, resume, checkpoints."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
from brax.training.acme import running_statistics

from vkhex.learn import agents, experiment, validate
from vkhex.learn.agents import offpolicy
from vkhex.sim import env as vkenv

# config.json keys a resume may not change (dotted; see vkhex.learn.rundir.resume_changes): the
# algorithm, and what sizes the saved TrainState (env batch, replay ring, networks, the
# env's randomization key and the observation size).
FIXED_ON_RESUME = (
    "algorithm",
    "checkpoint_buffer",
    "agent.algorithm",
    "agent.num_envs",
    "agent.buffer_size",
    "agent.actor_hidden_sizes",
    "agent.critic_hidden_sizes",
    "agent.num_critics",
    "agent.seed",
    "env.privileged_critic",
)
# Top-level flags that set agent fields (named in range errors).
_FLAGS = {
    "num_envs": "--num_envs",
    "num_timesteps": "--num_timesteps",
    "eval_every": "--eval_every",
}


def preset_names() -> tuple[str, ...]:
    return tuple(agents.PRESETS)


def agent_config_from_json(record: dict[str, Any]) -> agents.OffPolicyConfig:
    fields = {f.name: f for f in dataclasses.fields(agents.OffPolicyConfig)}
    values = {k: tuple(v) if isinstance(v, list) else v for k, v in record.items() if k in fields}
    return agents.OffPolicyConfig(**values)


def make_agent_config(
    args: experiment.RunArgs,
    preset: str,
    env_config: Any,
    resume: dict | None,
) -> agents.OffPolicyConfig:
    """The run's config: the preset's (or the resumed run's) with the flags applied.
    Raises UsageError for an unknown or mistyped --agent key or a value out of range."""
    overrides = validate.agent_overrides(
        agents.OffPolicyConfig, args.agent_overrides, fixed=("algorithm",)
    )
    if resume is not None:
        cfg = agent_config_from_json(resume["agent"])
    else:
        cfg = agents.make_config(preset, args.algorithm)
        overrides = {"episode_length": vkenv.episode_steps(env_config), "seed": 0, **overrides}
    for name in (*_FLAGS, "seed"):
        value = getattr(args, name)
        if value is not None:
            overrides[name] = value
    try:
        cfg = dataclasses.replace(cfg, **overrides)
    except ValueError as e:
        raise validate.UsageError(str(e)) from None
    validate.check_agent_config(cfg, _FLAGS)
    return cfg


def make_record(
    args: experiment.RunArgs, preset: str, env_config: Any, resume: dict | None
) -> tuple[dict[str, Any], agents.OffPolicyConfig]:
    """(what config.json holds, the agent config), checked; nothing is built or written."""
    cfg = make_agent_config(args, preset, env_config, resume)
    n = jax.device_count()
    if cfg.num_envs % n or cfg.batch_size % n:
        raise validate.UsageError(
            f"num_envs {cfg.num_envs} and batch_size {cfg.batch_size} must divide by the "
            f"{n} devices"
        )
    with_buffer = args.checkpoint_buffer
    if resume is not None and args.checkpoint_buffer:
        with_buffer = resume["checkpoint_buffer"]
    record = {
        "algorithm": cfg.algorithm,
        "preset": preset,
        "checkpoint_buffer": with_buffer,
        "agent": dataclasses.asdict(cfg),
        "env": env_config.to_dict(),
    }
    return record, cfg


def policy_like(cfg: agents.OffPolicyConfig, obs_size: int, action_size: int) -> Any:
    """A pytree shaped like ``TrainState.policy_params`` for restoring."""
    nets = agents.networks_from_config(cfg, obs_size, action_size)
    actor, _ = nets.init(jax.random.PRNGKey(0))
    return (running_statistics.init_state(jax.numpy.zeros((obs_size,))), actor)


def _strip_buffer(state: offpolicy.TrainState) -> offpolicy.TrainState:
    return state.replace(buffer=None)


def train(ctx: experiment.RunContext) -> None:
    cfg = ctx.agent_config
    env = vkenv.VkHexEnv(ctx.env_config)
    rand = env.randomization_fn
    with_buffer = ctx.record["checkpoint_buffer"]

    init_state, start = None, None
    if ctx.resume_dir is not None and ctx.checkpointer.steps():
        init_fn, _ = offpolicy.make_train(env, cfg, rand)
        like = jax.eval_shape(init_fn, jax.random.PRNGKey(cfg.seed))
        if with_buffer:
            start, init_state = ctx.checkpointer.restore("state", like, quarantine=True)
        else:
            start, restored = ctx.checkpointer.restore(
                "state", _strip_buffer(like), quarantine=True
            )
            fresh = init_fn(jax.random.PRNGKey(cfg.seed))
            init_state = restored.replace(buffer=fresh.buffer)
        print(f"resumed from env step {start:,} ({ctx.resume_dir})", flush=True)
    elif ctx.resume_dir is not None:
        print(f"{ctx.resume_dir} has no checkpoint yet: starting it afresh", flush=True)

    spi = cfg.steps_per_iteration
    total = math.ceil(math.ceil(cfg.num_timesteps / spi) / max(1, cfg.eval_every // spi))
    total *= max(1, cfg.eval_every // spi) * spi
    ctx.begin(total, start)

    # With a privileged critic the policy item keeps only the actor's normalizer entries,
    # so load_policy, export and deploy see the plain 17-D policy either way.
    _, actor_obs_size = agents.observation_sizes(env)

    def checkpoint_fn(step: int, state: offpolicy.TrainState) -> None:
        saved = state if with_buffer else _strip_buffer(state)
        deployed = state.deployed_policy_params(cfg.deploy_average)
        policy = agents.actor_policy_params(deployed, actor_obs_size)
        params = (state.actor_params, state.critic_params, state.log_alpha, state.normalizer)
        ctx.save(step, saved, policy, must_be_finite=params)
        ctx.interrupt.check()

    offpolicy.train(
        env,
        cfg,
        progress_fn=ctx.report,
        checkpoint_fn=checkpoint_fn,
        init_state=init_state,
        randomization_fn=rand,
        on_step=ctx.tick,
        should_stop=lambda: ctx.interrupt.requested,
    )
