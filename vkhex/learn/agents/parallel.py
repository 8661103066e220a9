"""Data parallelism for the off-policy trainer over a 1-D device mesh.

Layout (one mesh axis, `AXIS`, over the devices; a mesh of one device is the
single-device trainer, the same code):

- env states: split along the env axis; device k steps envs
  [k N/D, (k+1) N/D) for N = num_envs, D devices;
- replay ring [rows, N, ...] (vkhex.learn.agents.replay.EnvRingState): split along the
  env axis the same way, so each device stores the transitions of its own envs;
- parameters, optimizer states, normalizer, counters, RNG key: replicated.

Two parallel styles, each where it fits:

- `shard_map` (explicit per-device code) for the env step and reset and for the
  replay gather. Each device steps its own envs with no cross-device traffic
  (under jit's automatic partitioning MJX's batched solver loop would all-reduce
  its stopping test across devices every iteration), and gathers its block of
  the minibatch from its own columns (automatic partitioning cannot know the
  indices are local and would move buffer rows between devices).
- jit's automatic partitioning (GSPMD) for everything that acts on a global
  batch: the policy's actions, the normalizer update and the gradient steps on
  the [batch_size] minibatch, sharded along the batch. The losses are means over
  the global batch, so XLA inserts the all-reduce of gradients (the
  data-parallel `pmean`) itself, and every random draw (exploration noise, the
  losses' action samples, the replay indices) has its global shape: with
  partitionable threefry (JAX's default) the values do not depend on the
  sharding. A D-device run therefore computes the same numbers as a 1-device
  run with the same global sizes and seed, up to floating-point summation order
  in the reductions; per-device `shard_map` losses would instead draw different
  noise per device count.

Sizes are global: `num_envs` and `batch_size` are split over the devices and
must divide by their number (`check_divisible`).
"""

import functools
import os
from collections.abc import Callable, Sequence
from typing import Any

import jax
import numpy as np
from brax.envs.base import Env, State
from brax.envs.wrappers import training as brax_training
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from vkhex.learn.agents.replay import EnvRingState, Transition, env_ring_gather
from vkhex.learn.agents.wrappers import RandomizationFn, episodic

AXIS = "envs"


def make_mesh(devices: Sequence[jax.Device] | None = None) -> Mesh:
    """1-D mesh over `devices`, default `jax.devices()`.

    With several processes (`jax.distributed.initialize`) `jax.devices()` holds
    every process's devices, so one jitted program spans all hosts.
    """
    devices = list(jax.devices() if devices is None else devices)
    if not devices:
        raise ValueError("no devices for the mesh")
    return Mesh(np.array(devices), (AXIS,))


def initialize_distributed(
    coordinator_address: str | None = None,
    num_processes: int | None = None,
    process_id: int | None = None,
) -> None:
    """`jax.distributed.initialize` for a multi-host run; call before any other JAX call.

    Unset arguments come from VKHEX_COORDINATOR_ADDRESS (else JAX's own
    JAX_COORDINATOR_ADDRESS), VKHEX_NUM_PROCESSES and VKHEX_PROCESS_ID, and
    otherwise from JAX's cluster detection (Slurm, Open MPI, Kubernetes, Cloud
    TPU). See docs/multi_gpu.md.
    """
    env = os.environ
    coordinator_address = coordinator_address or env.get("VKHEX_COORDINATOR_ADDRESS")
    if num_processes is None and "VKHEX_NUM_PROCESSES" in env:
        num_processes = int(env["VKHEX_NUM_PROCESSES"])
    if process_id is None and "VKHEX_PROCESS_ID" in env:
        process_id = int(env["VKHEX_PROCESS_ID"])
    jax.distributed.initialize(
        coordinator_address=coordinator_address,
        num_processes=num_processes,
        process_id=process_id,
    )


def check_divisible(num_envs: int, batch_size: int, num_devices: int) -> None:
    """Raises ValueError unless the global sizes split evenly over the devices."""
    bad = [
        f"{name}={value}"
        for name, value in (("num_envs", num_envs), ("batch_size", batch_size))
        if value % num_devices
    ]
    if bad:
        raise ValueError(
            f"{' and '.join(bad)} not divisible by the {num_devices} devices of the mesh: "
            f"num_envs and batch_size are global and split evenly across devices"
        )
    if num_envs * batch_size >= 2**31:
        raise ValueError("num_envs * batch_size must be < 2**31 (int32 replay indices)")


def replicated(mesh: Mesh) -> NamedSharding:
    return NamedSharding(mesh, P())


def env_sharding(mesh: Mesh) -> NamedSharding:
    """Leaves [num_envs, ...] split along the envs."""
    return NamedSharding(mesh, P(AXIS))


def ring_sharding(mesh: Mesh) -> NamedSharding:
    """Replay leaves [rows, num_envs, ...] split along the envs."""
    return NamedSharding(mesh, P(None, AXIS))


class ShardedRandomizationVmapWrapper(brax_training.DomainRandomizationVmapWrapper):
    """Brax's DomainRandomizationVmapWrapper for the env block of one device.

    `randomization_fn(sys)` gives the systems of all `num_envs` envs; inside a
    `shard_map` over `axis_name`, device k steps envs [k n, (k+1) n) with their
    own systems, n = num_envs // num_shards, so env i has the same system on any
    number of devices. (Brax's PPO instead gives every device the same n systems.)
    """

    def __init__(
        self,
        env: Env,
        randomization_fn: Callable[[Any], tuple[Any, Any]],
        num_envs: int,
        num_shards: int,
        axis_name: str = AXIS,
    ):
        super().__init__(env, randomization_fn)
        self._local = num_envs // num_shards
        self._axis_name = axis_name

    def _local_sys(self) -> Any:
        start = jax.lax.axis_index(self._axis_name) * self._local

        def local(axis: int | None, x: jax.Array) -> jax.Array:
            if axis is None:
                return x
            return jax.lax.dynamic_slice_in_dim(x, start, self._local, axis)

        return jax.tree.map(local, self._in_axes, self._sys_v, is_leaf=lambda a: a is None)

    def reset(self, rng: jax.Array) -> State:
        def reset(sys: Any, rng: jax.Array) -> State:
            with self.v_env_fn(sys) as v_env:
                return v_env.reset(rng)

        return jax.vmap(reset, in_axes=[self._in_axes, 0])(self._local_sys(), rng)

    def step(self, state: State, action: jax.Array) -> State:
        def step(sys: Any, s: State, a: jax.Array) -> State:
            with self.v_env_fn(sys) as v_env:
                return v_env.step(s, a)

        return jax.vmap(step, in_axes=[self._in_axes, 0, 0])(self._local_sys(), state, action)


def wrap_env_sharded(
    env: Env,
    num_envs: int,
    num_shards: int,
    episode_length: int,
    action_repeat: int = 1,
    randomization_fn: RandomizationFn | None = None,
    key: jax.Array | None = None,
) -> Env:
    """`vkhex.learn.agents.wrappers.wrap_env` for one device's block of a sharded batch.

    Called inside a `shard_map` over AXIS, reset/step take that device's
    `num_envs // num_shards` envs. randomization_fn gets `num_envs` keys split
    from `key`, as wrap_env gives them, and device k uses systems of its block.
    """
    if randomization_fn is None:
        inner = brax_training.VmapWrapper(env)
    else:
        keys = jax.random.split(key if key is not None else jax.random.PRNGKey(0), num_envs)
        inner = ShardedRandomizationVmapWrapper(
            env, functools.partial(randomization_fn, rng=keys), num_envs, num_shards
        )
    return episodic(inner, episode_length, action_repeat)


def sharded_env_fns(
    env: Env, mesh: Mesh
) -> tuple[Callable[[jax.Array], State], Callable[[State, jax.Array], State]]:
    """(reset(rng [N, 2]), step(state, action [N, A])) of a `wrap_env_sharded` env.

    Both run per device on its env block (shard_map); every leaf of the state
    has the leading env axis N and is split along it.
    """
    spec = P(AXIS)
    # check_vma=False: env code (MJX's solver) is not written for shard_map's
    # varying-axis typing (a lax.cond branch returning a constant fails the check);
    # every output here is per-env data, split along the envs, so nothing is
    # claimed replicated that is not.
    shard = functools.partial(jax.shard_map, mesh=mesh, out_specs=spec, check_vma=False)
    return shard(env.reset, in_specs=spec), shard(env.step, in_specs=(spec, spec))


def sharded_gather(
    mesh: Mesh, data: Transition, row: jax.Array, env: jax.Array, num_envs: int
) -> Transition:
    """`env_ring_gather` with each device reading only its own env columns.

    data: leaves [rows, num_envs, ...] split along the envs; row, env: int32
    [batch] global indices where batch block k holds envs of env block k only
    (`replay.env_ring_indices`). Returns leaves [batch, ...] split along the batch.
    """
    local = num_envs // mesh.shape[AXIS]

    def gather(data: Transition, row: jax.Array, env: jax.Array) -> Transition:
        return env_ring_gather(data, row, env - jax.lax.axis_index(AXIS) * local)

    return jax.shard_map(
        gather, mesh=mesh, in_specs=(P(None, AXIS), P(AXIS), P(AXIS)), out_specs=P(AXIS)
    )(data, row, env)


def train_state_shardings(mesh: Mesh, abstract_state: Any) -> Any:
    """Shardings of a TrainState: env state and replay data split, the rest replicated."""
    rep = replicated(mesh)
    shardings = jax.tree.map(lambda _: rep, abstract_state)
    buffer: EnvRingState = abstract_state.buffer
    return shardings.replace(
        env_state=jax.tree.map(lambda _: env_sharding(mesh), abstract_state.env_state),
        explore_noise=env_sharding(mesh),
        buffer=shardings.buffer.replace(
            data=jax.tree.map(lambda _: ring_sharding(mesh), buffer.data)
        ),
    )
