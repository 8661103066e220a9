"""A tiny pure-JAX Brax Env for agent tests: a 2-D point mass driven to a goal.

obs [6] = (position, velocity, goal - position); action [2] in [-1, 1] scaled to an
acceleration; reward = -distance to the goal (m); the episode terminates when the
mass is within `goal_radius` of the goal (value 0 from then on is the best
possible, so termination never rewards giving up).

Also ``numbered_transitions``: replay transitions whose values tell where they came from.
"""

import jax
import jax.numpy as jp
import numpy as np
from brax.envs.base import Env, State

from vkhex.learn.agents import replay


def numbered_transitions(start: int, n: int) -> replay.Transition:
    """n transitions numbered start..start+n-1: obs (v, -v), action v, reward v."""
    v = np.arange(start, start + n, dtype=np.float32)
    return replay.Transition(
        obs=np.stack([v, -v], -1),
        action=v[:, None],
        reward=v,
        discount=np.ones(n, np.float32),
        next_obs=np.stack([v + 0.5, -v], -1),
        truncation=np.zeros(n, np.float32),
    )


class PointMass(Env):
    def __init__(
        self,
        dt: float = 0.1,
        max_accel: float = 2.0,
        damping: float = 0.1,
        goal_radius: float = 0.1,
        arena: float = 1.0,
    ):
        self.dt = dt
        # Randomizable parameters, in the `sys` slot that Brax's
        # DomainRandomizationVmapWrapper swaps per env.
        self.sys = {"max_accel": jp.float32(max_accel)}
        self.damping = damping
        self.goal_radius = goal_radius
        self.arena = arena

    @property
    def observation_size(self) -> int:
        return 6

    @property
    def action_size(self) -> int:
        return 2

    @property
    def backend(self) -> str:
        return "jax"

    def _obs(self, ps: dict[str, jax.Array]) -> jax.Array:
        return jp.concatenate([ps["pos"], ps["vel"], ps["goal"] - ps["pos"]])

    def reset(self, rng: jax.Array) -> State:
        k_pos, k_goal = jax.random.split(rng)
        ps = {
            "pos": jax.random.uniform(k_pos, (2,), minval=-self.arena, maxval=self.arena),
            "vel": jp.zeros((2,)),
            "goal": jax.random.uniform(k_goal, (2,), minval=-self.arena, maxval=self.arena),
        }
        zero = jp.zeros(())
        return State(
            pipeline_state=ps,
            obs=self._obs(ps),
            reward=zero,
            done=zero,
            metrics={"reward/distance": zero},
            info={},
        )

    def step(self, state: State, action: jax.Array) -> State:
        ps = state.pipeline_state
        accel = jp.clip(action, -1.0, 1.0) * self.sys["max_accel"]
        vel = (1.0 - self.damping) * ps["vel"] + accel * self.dt
        pos = ps["pos"] + vel * self.dt
        ps = {"pos": pos, "vel": vel, "goal": ps["goal"]}
        dist = jp.linalg.norm(ps["goal"] - pos)
        reward = -dist
        done = (dist < self.goal_radius).astype(jp.float32)
        return state.replace(
            pipeline_state=ps,
            obs=self._obs(ps),
            reward=reward,
            done=done,
            metrics={"reward/distance": reward},
        )
