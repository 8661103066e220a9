"""Fixed-capacity circular replay buffer on device, as a pytree of arrays."""

import jax
import jax.numpy as jp
from flax import struct


@struct.dataclass
class Transition:
    """One transition; every leaf has the same leading batch shape [...].

    discount is 0 on termination and 1 otherwise (also on truncation, where
    next_obs is the true final observation, not the auto-reset one).
    """

    obs: jax.Array  # [..., O] raw observation
    action: jax.Array  # [..., A] in [-1, 1]
    reward: jax.Array  # [...]
    discount: jax.Array  # [...] 1 - terminated
    next_obs: jax.Array  # [..., O] raw observation after the step
    truncation: jax.Array  # [...] 1 where the episode hit its time limit


@struct.dataclass
class ReplayState:
    data: Transition  # leaves [capacity, ...]
    position: jax.Array  # int32 [], next slot to write
    size: jax.Array  # int32 [], number of valid slots


def replay_init(example: Transition, capacity: int) -> ReplayState:
    """Empty buffer holding `capacity` copies of the shapes of `example` (no batch dim)."""
    data = jax.tree.map(lambda x: jp.zeros((capacity, *jp.shape(x)), jp.asarray(x).dtype), example)
    return ReplayState(data=data, position=jp.zeros((), jp.int32), size=jp.zeros((), jp.int32))


def capacity(state: ReplayState) -> int:
    return jax.tree.leaves(state.data)[0].shape[0]


def replay_insert(state: ReplayState, batch: Transition) -> ReplayState:
    """Writes a [N, ...] batch at the circular write position, overwriting the oldest."""
    cap = capacity(state)
    n = jax.tree.leaves(batch)[0].shape[0]
    if n > cap:
        raise ValueError(f"insert batch {n} larger than replay capacity {cap}")
    idx = (state.position + jp.arange(n, dtype=jp.int32)) % cap
    data = jax.tree.map(lambda buf, x: buf.at[idx].set(x.astype(buf.dtype)), state.data, batch)
    return ReplayState(
        data=data,
        position=(state.position + n) % cap,
        size=jp.minimum(state.size + n, cap),
    )


def replay_sample(state: ReplayState, key: jax.Array, batch_size: int) -> Transition:
    """Uniform sample with replacement of `batch_size` valid transitions, [batch_size, ...]."""
    idx = jax.random.randint(key, (batch_size,), 0, jp.maximum(state.size, 1))
    return jax.tree.map(lambda buf: buf[idx], state.data)


@struct.dataclass
class EnvRingState:
    """Replay ring laid out [rows, num_envs, ...]: row t holds one vectorized env step.

    Env-major columns let the buffer be split along the env axis across devices
    exactly like the env states that fill it (vkhex.learn.agents.parallel): every device
    writes and reads only its own columns.
    """

    data: Transition  # leaves [rows, num_envs, ...]
    position: jax.Array  # int32 [], next row to write
    size: jax.Array  # int32 [], number of valid rows

    @property
    def num_transitions(self) -> jax.Array:
        """int32 [], valid transitions (rows x envs)."""
        return self.size * jax.tree.leaves(self.data)[0].shape[1]


def env_ring_init(example: Transition, capacity: int, num_envs: int) -> EnvRingState:
    """Empty ring of `capacity // num_envs` rows of `num_envs` copies of `example`'s shapes.

    The capacity is rounded down to whole vectorized steps.
    """
    rows = capacity // num_envs
    if rows < 1:
        raise ValueError(f"replay capacity {capacity} holds no step of {num_envs} envs")
    data = jax.tree.map(
        lambda x: jp.zeros((rows, num_envs, *jp.shape(x)), jp.asarray(x).dtype), example
    )
    return EnvRingState(data=data, position=jp.zeros((), jp.int32), size=jp.zeros((), jp.int32))


def env_ring_insert(state: EnvRingState, batch: Transition) -> EnvRingState:
    """Writes one vectorized step, leaves [num_envs, ...], over the oldest row."""
    rows = jax.tree.leaves(state.data)[0].shape[0]
    data = jax.tree.map(
        lambda buf, x: jax.lax.dynamic_update_index_in_dim(
            buf, x.astype(buf.dtype), state.position, 0
        ),
        state.data,
        batch,
    )
    return EnvRingState(
        data=data,
        position=(state.position + 1) % rows,
        size=jp.minimum(state.size + 1, rows),
    )


def env_ring_indices(
    key: jax.Array, valid_rows: jax.Array, batch_size: int, num_envs: int
) -> tuple[jax.Array, jax.Array]:
    """Row and env index of each of `batch_size` samples, int32 [batch_size] each.

    Rows are uniform over the valid rows. Envs are stratified: sample j draws
    `(j * num_envs + r) // batch_size` with r uniform in [0, num_envs), i.e. a
    uniform env among those of the j-th of batch_size equal slices of [0,
    num_envs). Every (row, env) pair is equally likely for a sample at a
    uniformly random batch position, as with plain uniform sampling, and for
    any k dividing both sizes the k-th batch block draws only from the k-th env
    block, so a device holding one env block can gather its batch block locally.
    """
    k_row, k_env = jax.random.split(key)
    row = jax.random.randint(k_row, (batch_size,), 0, jp.maximum(valid_rows, 1))
    r = jax.random.randint(k_env, (batch_size,), 0, num_envs)
    env = (jp.arange(batch_size, dtype=jp.int32) * num_envs + r) // batch_size
    return row, env


def env_ring_gather(data: Transition, row: jax.Array, env: jax.Array) -> Transition:
    """Rows `data[row[j], env[j]]`, leaves [batch, ...]; data leaves [rows, envs, ...]."""
    return jax.tree.map(lambda buf: buf[row, env], data)
