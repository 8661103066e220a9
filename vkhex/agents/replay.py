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
