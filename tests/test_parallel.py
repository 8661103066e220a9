"""Data-parallel off-policy training: 2 forced CPU devices against 1, replay layout, errors.

The multi-device run needs `--xla_force_host_platform_device_count=2` before JAX
starts, so it runs in a subprocess (`_TWO_DEVICE_SCRIPT`) that prints JSON.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jp
import numpy as np
import pytest
from toy_env import PointMass, numbered_transitions

from vkhex.learn.agents import parallel, replay, wrap_env

TESTS = Path(__file__).resolve().parent

_TWO_DEVICE_SCRIPT = r"""
import dataclasses, json, re, sys
import vkhex  # sets PJRT_NPROC before JAX starts
import jax
import jax.numpy as jp
import numpy as np
from toy_env import PointMass
from vkhex.learn.agents import make_config, make_train

assert len(jax.devices()) == 2, jax.devices()


def randomize(sys_, rng):
    accel = jax.vmap(lambda k: jax.random.uniform(k, minval=0.5, maxval=2.0))(rng)
    return {"max_accel": accel}, {"max_accel": 0}


cfg = make_config(
    "paper", "sac", num_envs=8, episode_length=20, batch_size=32, buffer_size=800,
    learning_starts=32, actor_hidden_sizes=(16,), critic_hidden_sizes=(16,),
    alpha=None, init_alpha=0.1,
)
CHUNKS, ITERS = 3, 40
out = {}
states = {}
for n in (1, 2):
    init_fn, train_chunk = make_train(PointMass(), cfg, randomize, devices=jax.devices()[:n])
    s0 = init_fn(jax.random.PRNGKey(0))
    compiled = train_chunk.lower(s0, ITERS).compile()
    s = s0
    for _ in range(CHUNKS):
        s, m = compiled(s)
    states[n] = jax.device_get(s)
    env_leaf = jax.tree.leaves(s.env_state)[0]
    kernel = s.actor_params["params"]["Dense_0"]["kernel"]
    out[n] = {
        "mesh_devices": s.buffer.data.obs.sharding.num_devices,
        "env_shard_rows": env_leaf.addressable_shards[0].data.shape[0],
        "ring_shard_cols": s.buffer.data.obs.addressable_shards[0].data.shape[1],
        "param_devices": len(kernel.sharding.device_set),
        "param_replicated": kernel.sharding.is_fully_replicated,
        "update_steps": int(s.update_steps),
        "env_steps": int(s.env_steps),
        "actor_moved": float(max(
            np.max(np.abs(np.asarray(a) - np.asarray(b)))
            for a, b in zip(jax.tree.leaves(s0.actor_params), jax.tree.leaves(s.actor_params))
        )),
        "critic_loss": float(m["losses/critic"]),
    }
    if n == 2:
        ops = re.findall(r"= [^=]*? (all-gather|all-to-all|collective-permute|all-reduce)\(",
                         compiled.as_text())
        out["collectives"] = sorted(set(ops))


def max_diff(a, b):
    return max(float(np.max(np.abs(np.asarray(x, np.float64) - np.asarray(y, np.float64))))
               for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True))


def max_rel(a, b):
    return max(float(np.max(np.abs(np.asarray(x, np.float64) - np.asarray(y, np.float64))
                            / (1.0 + np.abs(np.asarray(x, np.float64)))))
               for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True))


one, two = states[1], states[2]
out["diff"] = {
    "actor_params": max_diff(one.actor_params, two.actor_params),
    "critic_params": max_diff(one.critic_params, two.critic_params),
    "target_critic_params": max_diff(one.target_critic_params, two.target_critic_params),
    "log_alpha": max_diff(one.log_alpha, two.log_alpha),
    "normalizer_rel": max_rel(one.normalizer, two.normalizer),
    "buffer": max_diff(one.buffer.data, two.buffer.data),
    "env_obs": max_diff(one.env_state.obs, two.env_state.obs),
}
out["rng_equal"] = bool(np.array_equal(one.rng, two.rng))

errors = {}
for name, overrides in (("num_envs", {"num_envs": 7}), ("batch_size", {"batch_size": 33})):
    try:
        make_train(PointMass(), dataclasses.replace(cfg, **overrides), devices=jax.devices())
        errors[name] = None
    except ValueError as e:
        errors[name] = str(e)
out["errors"] = errors
print("RESULT " + json.dumps(out))
"""


@pytest.fixture(scope="module")
def two_devices() -> dict:
    env = dict(os.environ)
    env["XLA_FLAGS"] = (
        env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2"
    ).strip()
    env["PYTHONPATH"] = os.pathsep.join(
        p for p in (str(TESTS), str(TESTS.parent), env.get("PYTHONPATH")) if p
    )
    proc = subprocess.run(
        [sys.executable, "-c", _TWO_DEVICE_SCRIPT],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    lines = [line for line in proc.stdout.splitlines() if line.startswith("RESULT ")]
    assert proc.returncode == 0 and lines, proc.stderr[-4000:]
    return json.loads(lines[-1][len("RESULT ") :])


def test_two_devices_split_envs_and_replay_and_replicate_params(two_devices):
    one, two = two_devices["1"], two_devices["2"]
    assert (one["mesh_devices"], two["mesh_devices"]) == (1, 2)
    assert (one["env_shard_rows"], two["env_shard_rows"]) == (8, 4)
    assert (one["ring_shard_cols"], two["ring_shard_cols"]) == (8, 4)
    assert two["param_devices"] == 2 and two["param_replicated"]


def test_two_devices_train_like_one(two_devices):
    one, two, diff = two_devices["1"], two_devices["2"], two_devices["diff"]
    print("1 vs 2 devices, max abs differences:", diff)
    assert one["update_steps"] == two["update_steps"] > 100
    assert one["env_steps"] == two["env_steps"] == 3 * 40 * 8
    assert one["actor_moved"] > 1e-3  # training changed the parameters
    assert two_devices["rng_equal"]
    # Same global samples and noise; only reduction order differs (float32 ulps).
    for key in ("actor_params", "critic_params", "target_critic_params", "log_alpha"):
        assert diff[key] < 1e-5, (key, diff[key])
    assert diff["normalizer_rel"] < 1e-5
    assert diff["buffer"] < 1e-5 and diff["env_obs"] < 1e-5
    np.testing.assert_allclose(one["critic_loss"], two["critic_loss"], rtol=1e-4)


def test_two_device_chunk_only_all_reduces(two_devices):
    # Gradients and statistics are all-reduced; nothing (the replay ring above
    # all) is all-gathered or moved between devices.
    assert two_devices["collectives"] == ["all-reduce"]


def test_indivisible_sizes_fail_clearly(two_devices):
    errors = two_devices["errors"]
    assert errors["num_envs"] is not None and "num_envs=7" in errors["num_envs"]
    assert "2 devices" in errors["num_envs"]
    assert errors["batch_size"] is not None and "batch_size=33" in errors["batch_size"]
    with pytest.raises(ValueError, match="num_envs=6 and batch_size=10 not divisible by the 4"):
        parallel.check_divisible(6, 10, 4)
    parallel.check_divisible(8, 32, 4)


# ---------------------------------------------------------------- replay ring (one device)


@pytest.mark.parametrize("batch_size,num_envs", [(32, 8), (8, 32), (24, 24)])
def test_env_ring_indices_are_block_local_and_uniform(batch_size, num_envs):
    key = jax.random.PRNGKey(3)
    draws = 2000
    keys = jax.random.split(key, draws)
    sample = jax.jit(
        jax.vmap(replay.env_ring_indices, in_axes=(0, None, None, None)), static_argnums=(2, 3)
    )
    rows, envs = map(np.asarray, sample(keys, jp.int32(5), batch_size, num_envs))
    assert rows.min() == 0 and rows.max() == 4  # only valid rows
    for d in (1, 2, 4, 8):
        if batch_size % d or num_envs % d:
            continue
        block_of_sample = np.arange(batch_size) // (batch_size // d)
        np.testing.assert_array_equal(
            envs // (num_envs // d), np.broadcast_to(block_of_sample, envs.shape)
        )
    pairs = rows * num_envs + envs
    counts = np.bincount(pairs.ravel(), minlength=5 * num_envs)
    expected = pairs.size / (5 * num_envs)
    assert np.all(np.abs(counts - expected) < 5 * np.sqrt(expected))  # 5 sigma


def test_env_ring_insert_and_gather_match_numpy():
    rows, n = 3, 4
    example = jax.tree.map(lambda x: x[0], numbered_transitions(0, 1))
    state = replay.env_ring_init(example, rows * n + 2, n)  # rounded down to 3 rows
    assert state.data.obs.shape == (rows, n, 2)
    insert = jax.jit(replay.env_ring_insert)
    ring = np.zeros((rows, n), np.float32)
    for step in range(5):
        v = 100.0 * step + np.arange(n, dtype=np.float32)
        state = insert(state, numbered_transitions(100 * step, n))
        ring[step % rows] = v
        np.testing.assert_array_equal(state.data.reward, ring)
        assert int(state.size) == min(step + 1, rows)
        assert int(state.num_transitions) == min(step + 1, rows) * n
    row, env = np.array([0, 2, 1, 1]), np.array([3, 0, 1, 3])
    mesh = parallel.make_mesh(jax.devices()[:1])
    got = jax.jit(lambda d, r, e: parallel.sharded_gather(mesh, d, r, e, n))(state.data, row, env)
    np.testing.assert_array_equal(got.reward, ring[row, env])
    np.testing.assert_array_equal(got.next_obs[:, 0], ring[row, env] + 0.5)


def test_sharded_randomization_matches_brax_wrapper_on_one_device():
    num_envs = 4

    def randomize(sys, rng):
        return {"max_accel": jp.arange(1, num_envs + 1, dtype=jp.float32)}, {"max_accel": 0}

    key = jax.random.PRNGKey(5)
    mesh = parallel.make_mesh(jax.devices()[:1])
    ref = wrap_env(PointMass(), num_envs, 10, randomization_fn=randomize, key=key)
    sharded = parallel.wrap_env_sharded(
        PointMass(), num_envs, 1, 10, randomization_fn=randomize, key=key
    )
    reset, step = parallel.sharded_env_fns(sharded, mesh)
    keys = jax.random.split(jax.random.PRNGKey(0), num_envs)
    action = jp.ones((num_envs, 2))
    want = ref.step(ref.reset(keys), action)
    got = jax.jit(lambda k: step(reset(k), action))(keys)
    np.testing.assert_allclose(got.obs, want.obs, rtol=1e-6)
    speed = np.linalg.norm(np.asarray(got.obs[:, 2:4]), axis=-1)
    np.testing.assert_allclose(speed, np.arange(1, num_envs + 1) * 0.1 * np.sqrt(2), rtol=1e-5)


class _ScanCondMass(PointMass):
    """PointMass whose step ends in MJX's line-search pattern: a scanned `lax.cond`
    whose false branch returns a constant (fails shard_map's varying-axis check)."""

    def step(self, state, action):
        state = super().step(state, action)

        def body(carry, _):
            x, go = carry
            return jax.lax.cond(go, lambda x: (x * 0.5, x > 0.1), lambda x: (x, False), x), None

        (reward, _), _ = jax.lax.scan(body, (state.reward, True), None, length=3)
        return state.replace(reward=reward)


def test_env_code_with_constant_cond_branches_runs_sharded():
    num_envs = 4
    mesh = parallel.make_mesh(jax.devices()[:1])
    reset, step = parallel.sharded_env_fns(
        parallel.wrap_env_sharded(_ScanCondMass(), num_envs, 1, 10), mesh
    )
    keys = jax.random.split(jax.random.PRNGKey(0), num_envs)
    action = jp.ones((num_envs, 2))
    got = jax.jit(lambda k: step(reset(k), action))(keys)
    ref = wrap_env(PointMass(), num_envs, 10)
    want = ref.step(ref.reset(keys), action)
    # Rewards are negative: one halving, then the loop stops.
    np.testing.assert_allclose(got.reward, 0.5 * np.asarray(want.reward), rtol=1e-6)
