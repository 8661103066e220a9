"""Env wrapping for off-policy training: vmap, episode limits, auto-reset keeping final obs."""

import functools
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jp
from brax.envs.base import Env, State, Wrapper
from brax.envs.wrappers import training as brax_training

from vkhex.learn.agents.replay import Transition


class FinalObsAutoResetWrapper(Wrapper):
    """Brax-style auto-reset (to the cached first state) that keeps the pre-reset obs.

    After each step `info['final_obs']` is the observation the step produced, and
    `obs` is the reset observation where `done`; off-policy targets need the former.
    """

    def reset(self, rng: jax.Array) -> State:
        state = self.env.reset(rng)
        state.info["first_pipeline_state"] = state.pipeline_state
        state.info["first_obs"] = state.obs
        state.info["final_obs"] = state.obs
        return state

    def step(self, state: State, action: jax.Array) -> State:
        info = dict(state.info)
        if "steps" in info:
            info["steps"] = jp.where(state.done, jp.zeros_like(info["steps"]), info["steps"])
        state = self.env.step(state.replace(info=info, done=jp.zeros_like(state.done)), action)

        def select(first: jax.Array, current: jax.Array) -> jax.Array:
            done = jp.reshape(state.done, state.done.shape + (1,) * (current.ndim - 1))
            return jp.where(done, first, current)

        pipeline_state = jax.tree.map(
            select, state.info["first_pipeline_state"], state.pipeline_state
        )
        info = dict(state.info)
        info["final_obs"] = state.obs
        obs = select(info["first_obs"], state.obs)
        return state.replace(pipeline_state=pipeline_state, obs=obs, info=info)


class PrivilegedObsWrapper(Wrapper):
    """Turns an env's ``{"state", "privileged_state"}`` observation into the one array
    ``privileged_state``, whose first ``actor_obs_size`` entries must be ``state``.

    The replay buffer then stores one vector per step; the critic reads all of it and
    the actor only its head (``OffPolicyNetworks.actor_obs_size``), so the policy still
    runs on the plain observation (asymmetric actor-critic). It goes over the vmap
    wrapper (Brax's domain-randomization wrapper calls the bare env, skipping any
    wrapper below it), and the env's ``step`` must not read ``state.obs``: VkHexEnv
    computes the next observation from ``pipeline_state``.
    """

    def reset(self, rng: jax.Array) -> State:
        state = self.env.reset(rng)
        return state.replace(obs=state.obs["privileged_state"])

    def step(self, state: State, action: jax.Array) -> State:
        state = self.env.step(state, action)
        return state.replace(obs=state.obs["privileged_state"])

    @property
    def observation_size(self) -> int:
        return observation_sizes(self.env)[0]


def decision_discount(discount: float, env: Env) -> float:
    """The discount per env step of a discount per 100 Hz tick (the trainers' configs give
    Table 2's 0.99 per tick, the paper's policy rate): ``discount ** env.ticks_per_step``.

    With a decision per gait cycle (70 ticks, the default) that is 0.99^70 = 0.49 per
    decision (0.70 at half a cycle), the same ~1 s horizon of robot time as the paper's;
    0.99 per decision would look 70 s ahead (the off-policy cpu preset uses 0.995 per tick,
    0.70 per decision: agents.config.CPU_DISCOUNT). Measured on issue 12's bandit model of
    the decision (toy, no physics): per decision 0.95 reached a velocity penalty of -0.69
    after 10k decisions, 0.70 -0.30.
    Envs without ``ticks_per_step`` step one tick.
    """
    return float(discount) ** int(getattr(env, "ticks_per_step", 1))


def observation_sizes(env: Env) -> tuple[int, int | None]:
    """(critic's observation size, actor's or None when the same) of a Brax env."""
    size = env.observation_size
    if isinstance(size, int):
        return size, None
    return int(size["privileged_state"][0]), int(size["state"][0])


def flatten_privileged(env: Env) -> Env:
    """``PrivilegedObsWrapper(env)`` if env observes a dict, else env."""
    return env if isinstance(env.observation_size, int) else PrivilegedObsWrapper(env)


def episodic(vectorized: Env, episode_length: int, action_repeat: int = 1) -> Env:
    """A vmapped env's outer wrappers: flat (privileged) observation, episode limit,
    auto-reset that keeps the final observation."""
    inner = flatten_privileged(vectorized)
    inner = brax_training.EpisodeWrapper(inner, episode_length, action_repeat)
    return FinalObsAutoResetWrapper(inner)


def transition_from_step(obs: jax.Array, action: jax.Array, nstate: State) -> Transition:
    """Replay transition of a step of a `wrap_env` env; obs, action: [N, O], [N, A].

    discount is 0 only on termination: a time-limit truncation bootstraps from
    `info['final_obs']`, the observation before the auto-reset.
    """
    truncation = nstate.info["truncation"]
    return Transition(
        obs=obs,
        action=action,
        reward=nstate.reward,
        discount=1.0 - nstate.done * (1.0 - truncation),
        next_obs=nstate.info["final_obs"],
        truncation=truncation,
    )


RandomizationFn = Callable[..., tuple[Any, Any]]


def wrap_env(
    env: Env,
    num_envs: int,
    episode_length: int,
    action_repeat: int = 1,
    randomization_fn: RandomizationFn | None = None,
    key: jax.Array | None = None,
) -> Env:
    """Vmap (or domain-randomized vmap) + EpisodeWrapper + FinalObsAutoResetWrapper.

    randomization_fn follows Brax's `train(randomization_fn=...)`:
    `randomization_fn(sys, rng[num_envs, 2]) -> (sys_v, in_axes)`; it is given
    `num_envs` keys split from `key`. The returned env's reset takes rng [num_envs, 2].
    """
    if randomization_fn is None:
        inner = brax_training.VmapWrapper(env)
    else:
        keys = jax.random.split(key if key is not None else jax.random.PRNGKey(0), num_envs)
        inner = brax_training.DomainRandomizationVmapWrapper(
            env, functools.partial(randomization_fn, rng=keys)
        )
    return episodic(inner, episode_length, action_repeat)
