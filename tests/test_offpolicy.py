"""Off-policy agents: losses vs NumPy, replay buffer, wrapper, learning, resume, retrace."""

import dataclasses
import math
import time

import jax
import jax.numpy as jp
import numpy as np
import pytest
from brax.training.acme import running_statistics
from flax import linen as nn
from toy_env import PointMass, numbered_transitions

from vkhex.learn.agents import (
    PRESETS,
    OffPolicyConfig,
    actor_policy_params,
    deterministic_policy,
    losses,
    make_config,
    make_evaluator,
    make_train,
    networks_from_config,
    observation_sizes,
    replay,
    train,
    transition_from_step,
    wrap_env,
)
from vkhex.learn.agents.networks import PERIODIC_STD_MAX, tanh_gaussian_log_prob

B, A, OBS, N = 32, 3, 5, 2
GAMMA = 0.97
EPISODE = 50


def _rng(seed: int = 0) -> np.random.Generator:
    return np.random.default_rng(seed)


def _np_tanh_gauss_logp(u, mean, log_std):
    z = (u - mean) / np.exp(log_std)
    gauss = -0.5 * z**2 - log_std - 0.5 * np.log(2 * np.pi)
    return np.sum(gauss - np.log(1.0 - np.tanh(u) ** 2), axis=-1)


# ---------------------------------------------------------------- array-level losses


def test_soft_and_td_targets_match_numpy():
    r = _rng()
    reward, discount = r.normal(size=B), r.integers(0, 2, B).astype(np.float32)
    next_q, logp, alpha = r.normal(size=(B, N)), r.normal(size=B), 0.3
    got = losses.soft_target(reward, discount, next_q, logp, alpha, GAMMA, reward_scale=2.0)
    want = 2.0 * reward + GAMMA * discount * (next_q.min(-1) - alpha * logp)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)
    got = losses.td_target(reward, discount, next_q, GAMMA)
    np.testing.assert_allclose(got, reward + GAMMA * discount * next_q.min(-1), rtol=1e-5)
    # Terminal transitions must not bootstrap at all.
    got = losses.td_target(reward, np.zeros(B), next_q, GAMMA)
    np.testing.assert_allclose(got, reward, rtol=1e-6)


def test_critic_and_actor_objectives_match_numpy():
    r = _rng(1)
    q, y, logp = r.normal(size=(B, N)), r.normal(size=B), r.normal(size=B)
    want = 0.5 * sum(np.mean((q[:, i] - y) ** 2) for i in range(N))
    np.testing.assert_allclose(losses.critic_mse(q, y), want, rtol=1e-5)
    want = np.mean(0.2 * logp - q.min(-1))
    np.testing.assert_allclose(losses.sac_actor_objective(q, logp, 0.2), want, rtol=1e-5)
    np.testing.assert_allclose(losses.deterministic_actor_objective(q), -q[:, 0].mean(), rtol=1e-5)


def test_alpha_objective_value_and_gradient():
    logp = _rng(2).normal(size=B)
    target = -float(A)
    value, grad = jax.value_and_grad(losses.alpha_objective)(jp.float32(0.4), logp, target)
    np.testing.assert_allclose(value, -0.4 * np.mean(logp + target), rtol=1e-5)
    np.testing.assert_allclose(grad, -np.mean(logp + target), rtol=1e-5)


def test_smoothed_target_action_and_polyak_match_numpy():
    r = _rng(3)
    a, eps = np.tanh(r.normal(size=(B, A))), r.normal(size=(B, A))
    got = losses.smoothed_target_action(a, eps, 0.4, 0.5)
    np.testing.assert_allclose(got, np.clip(a + np.clip(0.4 * eps, -0.5, 0.5), -1, 1), rtol=1e-6)
    target = {"w": r.normal(size=(4, 3)), "b": [r.normal(size=3)]}
    online = {"w": r.normal(size=(4, 3)), "b": [r.normal(size=3)]}
    got = losses.polyak(target, online, 0.05)
    np.testing.assert_allclose(got["w"], 0.95 * target["w"] + 0.05 * online["w"], rtol=1e-6)
    np.testing.assert_allclose(got["b"][0], 0.95 * target["b"][0] + 0.05 * online["b"][0])


def test_tanh_gaussian_log_prob_matches_numpy():
    r = _rng(4)
    u, mean, log_std = r.normal(size=(B, A)), r.normal(size=(B, A)), r.normal(size=(B, A)) * 0.5
    got = tanh_gaussian_log_prob(jp.asarray(u), jp.asarray(mean), jp.asarray(log_std))
    np.testing.assert_allclose(got, _np_tanh_gauss_logp(u, mean, log_std), rtol=1e-4, atol=1e-4)


def test_periodic_squash_features_and_log_prob_match_numpy():
    """On the periodic entries the action is u wrapped onto [-1, 1) (not tanh), the critic
    reads (cos pi a, sin pi a) and the log-density has no tanh Jacobian there."""
    from vkhex.learn.agents.networks import action_features, perturb, squash

    r = _rng(9)
    periodic = (1, 2)
    u, mean = 3.0 * r.normal(size=(B, A)), r.normal(size=(B, A))
    log_std = 0.5 * r.normal(size=(B, A))
    want = np.tanh(u)
    want[:, 1:] = (u[:, 1:] + 1.0) % 2.0 - 1.0
    np.testing.assert_allclose(squash(jp.asarray(u), periodic), want, atol=1e-6)
    assert np.all(want[:, 1:] >= -1.0) and np.all(want[:, 1:] < 1.0)
    feats = np.asarray(action_features(jp.asarray(want), periodic))
    np.testing.assert_allclose(feats[:, 0], want[:, 0], atol=1e-7)
    np.testing.assert_allclose(feats[:, 1:3], np.cos(np.pi * want[:, 1:]), atol=1e-6)
    np.testing.assert_allclose(feats[:, 3:5], np.sin(np.pi * want[:, 1:]), atol=1e-6)
    # a = -1 and a = +1 are one action to the critic.
    ends = np.asarray(action_features(jp.asarray([[0.3, -1.0, 0.2], [0.3, 1.0, 0.2]]), periodic))
    np.testing.assert_allclose(ends[0], ends[1], atol=1e-6)
    got = tanh_gaussian_log_prob(jp.asarray(u), jp.asarray(mean), jp.asarray(log_std), periodic)
    z = (u - mean) * np.exp(-log_std)
    gauss = -0.5 * z**2 - log_std - 0.5 * np.log(2 * np.pi)
    ldj = np.log(1.0 - np.tanh(u[:, :1]) ** 2 + 1e-30)
    mask = np.abs(u[:, 0]) < 4  # where the NumPy tanh Jacobian is accurate
    np.testing.assert_allclose(
        np.asarray(got)[mask], (gauss.sum(-1) - ldj[:, 0])[mask], rtol=1e-4, atol=1e-4
    )
    moved = np.asarray(perturb(jp.asarray(want), jp.full((B, A), 0.5), periodic))
    np.testing.assert_allclose(moved[:, 0], np.clip(want[:, 0] + 0.5, -1, 1), atol=1e-6)
    np.testing.assert_allclose(moved[:, 1:], (want[:, 1:] + 1.5) % 2.0 - 1.0, atol=1e-6)


def test_periodic_networks_act_and_criticise_round_the_circle():
    """A SAC and a TD3 network of the cpu preset's kind: the mode and samples of the
    periodic entries are wraps of the actor's outputs, the critic is the same at a = -1
    and +1 there, and a gradient through the critic reaches the actor across the seam."""
    periodic = (1, 2)
    obs = jp.asarray(_rng(10).normal(size=(B, OBS)), jp.float32)
    for algorithm in ("sac", "td3"):
        cfg = make_config(
            "paper",
            algorithm,
            actor_hidden_sizes=(8,),
            critic_hidden_sizes=(8,),
            periodic_entries=periodic,
        )
        nets = networks_from_config(cfg, OBS, A)
        actor, critic = nets.init(jax.random.PRNGKey(1))
        norm = running_statistics.init_state(jp.zeros((OBS,)))
        out = nets.actor_apply(norm, actor, obs)
        raw = nets.gaussian(out)[0] if nets.stochastic else out
        mode = np.asarray(nets.mode(out))
        np.testing.assert_allclose(mode[:, 1:], (np.asarray(raw)[:, 1:] + 1) % 2 - 1, atol=1e-6)
        if nets.stochastic:  # the periodic entries' std stops where a circle's entropy does
            wide = nets.gaussian(jp.full((1, 2 * A), 10.0))[1]
            np.testing.assert_allclose(np.exp(wide[0, 1:]), PERIODIC_STD_MAX, rtol=1e-6)
            assert float(np.exp(wide[0, 0])) == pytest.approx(np.exp(cfg.log_std_max))
        a = jp.asarray([[0.2, -1.0, 0.5], [0.2, 1.0, 0.5]])
        q = np.asarray(nets.critic_apply(norm, critic, obs[:2] * 0 + obs[:1], a))
        np.testing.assert_allclose(q[0], q[1], rtol=1e-5, atol=1e-6)

        def value(params, nets=nets, norm=norm, critic=critic):
            o = nets.actor_apply(norm, params, obs)
            return jp.mean(nets.critic_apply(norm, critic, obs, nets.mode(o)))

        grads = jax.grad(value)(actor)
        assert all(np.all(np.isfinite(g)) for g in jax.tree.leaves(grads))
        assert max(float(np.max(np.abs(g))) for g in jax.tree.leaves(grads)) > 0
    with pytest.raises(ValueError, match="periodic_entries"):
        networks_from_config(make_config("paper", "sac", periodic_entries=(7,)), OBS, A)


def test_greedy_action_search_finds_another_hill_and_pull_to_matches_numpy():
    """losses.greedy_action on a Q with two hills: from a mode on the low hill it returns
    an action on the high one (gain > 0), and never one worse than the mode; pull_to is
    the squared pre-squash distance (atanh on tanh entries, the short way round on
    periodic ones)."""
    periodic = (1,)
    high = jp.asarray([0.6, -0.9, 0.0])
    low = jp.asarray([-0.6, 0.5, 0.0])

    def q_fn(a):
        d_high = jp.sum(jp.square(wrap(a - high)), axis=-1)
        d_low = jp.sum(jp.square(wrap(a - low)), axis=-1)
        return jp.maximum(2.0 - 4.0 * d_high, 1.0 - 4.0 * d_low)

    def wrap(d):
        return d.at[..., 1].set((d[..., 1] + 1.0) % 2.0 - 1.0)

    mode = jp.broadcast_to(low, (B, A))
    best, gain = losses.greedy_action(q_fn, jax.random.PRNGKey(0), mode, 64, 0.1, periodic)
    best, gain = np.asarray(best), np.asarray(gain)
    assert np.all(gain >= 0.0)
    on_high = np.asarray(q_fn(jp.asarray(best))) > 1.0  # above the low hill's top
    assert np.mean(on_high) > 0.9 and np.all(gain[on_high] > 0.0)
    r = _rng(12)
    pre = 2.0 * r.normal(size=(B, A))
    target = r.uniform(-1.0, 1.0, size=(B, A))
    got = np.asarray(losses.pull_to(jp.asarray(pre), jp.asarray(target), periodic))
    bounded = (pre - np.arctanh(np.clip(target, -0.995, 0.995))) ** 2
    mode_p = (pre[:, 1] + 1.0) % 2.0 - 1.0
    bounded[:, 1] = (((mode_p - target[:, 1]) + 1.0) % 2.0 - 1.0) ** 2
    np.testing.assert_allclose(got, bounded.mean(-1), rtol=1e-4, atol=1e-5)


# ---------------------------------------------------------------- network-level losses


@pytest.fixture(scope="module")
def loss_setup():
    """Small SAC and TD3 networks, a non-trivial normalizer and a random batch."""
    r = _rng(5)
    cfg_sac = make_config("paper", "sac", actor_hidden_sizes=(8,), critic_hidden_sizes=(8,))
    cfg_td3 = make_config("paper", "td3", actor_hidden_sizes=(8,), critic_hidden_sizes=(8,))
    sac = networks_from_config(cfg_sac, OBS, A)
    td3 = networks_from_config(cfg_td3, OBS, A)
    norm = running_statistics.init_state(jp.zeros((OBS,)))
    norm = running_statistics.update(norm, jp.asarray(r.normal(2.0, 3.0, (64, OBS)), jp.float32))
    batch = replay.Transition(
        obs=jp.asarray(r.normal(size=(B, OBS)), jp.float32),
        action=jp.asarray(np.tanh(r.normal(size=(B, A))), jp.float32),
        reward=jp.asarray(r.normal(size=B), jp.float32),
        discount=jp.asarray(r.integers(0, 2, B), jp.float32),
        next_obs=jp.asarray(r.normal(size=(B, OBS)), jp.float32),
        truncation=jp.zeros(B),
    )
    keys = jax.random.split(jax.random.PRNGKey(0), 4)
    return dict(sac=sac, td3=td3, norm=norm, batch=batch, keys=keys)


def test_networks_normalize_observations(loss_setup):
    nets, norm, obs = loss_setup["sac"], loss_setup["norm"], loss_setup["batch"].obs
    want = (np.asarray(obs) - np.asarray(norm.mean)) / np.asarray(norm.std)
    np.testing.assert_allclose(nets.preprocess(norm, obs), want, rtol=1e-5, atol=1e-5)
    assert float(np.min(norm.std)) > 2.0  # the statistics are not the identity


class _PlainActor(nn.Module):
    """[64, 64] tanh MLP with flax's default Dense init throughout (the reference)."""

    out: int

    @nn.compact
    def __call__(self, x):
        x = nn.tanh(nn.Dense(64)(x))
        x = nn.tanh(nn.Dense(64)(x))
        return nn.Dense(self.out)(x)


@pytest.mark.parametrize("algorithm", ["sac", "td3"])
def test_actor_init_scale_starts_at_the_zero_action(algorithm, loss_setup):
    """actor_init_scale shrinks only the output layer: 1.0 is flax's init exactly, and
    0.01 gives mean actions near 0 (the gait prior's gait under the cpu/fast presets)."""
    obs = loss_setup["batch"].obs
    key = jax.random.PRNGKey(3)
    means = {}
    for scale in (1.0, 0.01):
        cfg = make_config("paper", algorithm, actor_hidden_sizes=(64, 64), actor_init_scale=scale)
        nets = networks_from_config(cfg, OBS, A)
        actor, _ = nets.init(key)
        means[scale] = np.asarray(nets.mode(nets.actor_apply(loss_setup["norm"], actor, obs)))
        layers = sorted(actor["params"])
        if scale == 1.0:
            want = _PlainActor(2 * A if algorithm == "sac" else A).init(
                jax.random.split(key)[0], jp.zeros((1, OBS))
            )
            for name in layers:
                np.testing.assert_array_equal(
                    actor["params"][name]["kernel"], want["params"][name]["kernel"]
                )
    assert np.abs(means[1.0]).mean() > 0.1
    assert np.abs(means[0.01]).max() < 0.05


def test_asymmetric_actor_reads_only_its_head_and_deploys_on_it(loss_setup):
    """Privileged critic: the actor sees the first K entries, the critic all; the cut
    (normalizer, actor) pair runs the same policy on the K-entry observation alone."""
    k = 3
    cfg = make_config("paper", "sac", actor_hidden_sizes=(8,), critic_hidden_sizes=(8,))
    nets = networks_from_config(cfg, OBS, A, actor_obs_size=k)
    actor, critic = nets.init(jax.random.PRNGKey(1))
    norm, obs = loss_setup["norm"], loss_setup["batch"].obs
    act = loss_setup["batch"].action
    tail = obs.at[:, k:].add(5.0)  # change only what the critic alone sees
    np.testing.assert_array_equal(
        nets.actor_apply(norm, actor, obs), nets.actor_apply(norm, actor, tail)
    )
    assert not np.allclose(
        nets.critic_apply(norm, critic, obs, act), nets.critic_apply(norm, critic, tail, act)
    )
    cut_norm, cut_actor = actor_policy_params((norm, actor), k)
    assert cut_norm.mean.shape == (k,) and cut_norm.std.shape == (k,)
    plain = networks_from_config(cfg, k, A)  # what load_policy builds
    np.testing.assert_allclose(
        deterministic_policy(plain, (cut_norm, cut_actor))(obs[:, :k]),
        deterministic_policy(nets, (norm, actor))(obs),
        rtol=1e-6,
        atol=1e-6,
    )
    assert actor_policy_params((norm, actor), None)[0] is norm


def test_privileged_obs_wrapper_flattens_for_the_replay():
    """A dict-observing env becomes one vector whose head is the policy's input."""

    class DictObs(PointMass):
        @property
        def observation_size(self):
            return {"state": (2,), "privileged_state": (2 + 1,)}

        def _dict(self, state):
            extra = state.obs[..., :1] * 0.0 + 7.0
            return state.replace(
                obs={
                    "state": state.obs[..., :2],
                    "privileged_state": jp.concatenate([state.obs[..., :2], extra], -1),
                }
            )

        def reset(self, rng):
            return self._dict(super().reset(rng))

        def step(self, state, action):
            return self._dict(super().step(state.replace(obs=state.obs[..., :2]), action))

    env = DictObs()
    assert observation_sizes(env) == (3, 2)
    wrapped = wrap_env(env, num_envs=N, episode_length=EPISODE)
    assert wrapped.observation_size == 3
    state = wrapped.reset(jax.random.split(jax.random.PRNGKey(0), N))
    state = wrapped.step(state, jp.zeros((N, env.action_size)))
    assert state.obs.shape == (N, 3)
    np.testing.assert_array_equal(state.obs[:, 2], 7.0)


def test_sac_losses_match_numpy(loss_setup):
    s = loss_setup
    nets, norm, batch, (k_net, k_tgt, k_crit, k_act) = s["sac"], s["norm"], s["batch"], s["keys"]
    actor, critic = nets.init(k_net)
    _, target = nets.init(k_tgt)
    cfg = losses.LossConfig(GAMMA, 1.0, -float(A), 0.0, 0.5)
    alpha = 0.2

    def np_sample(obs, key):
        out = np.asarray(nets.actor_apply(norm, actor, obs))
        mean, log_std = out[:, :A], np.clip(out[:, A:], nets.log_std_min, nets.log_std_max)
        u = mean + np.exp(log_std) * np.asarray(jax.random.normal(key, mean.shape))
        return np.tanh(u), _np_tanh_gauss_logp(u, mean, log_std)

    a2, logp2 = np_sample(batch.next_obs, k_crit)
    next_q = np.asarray(nets.critic_apply(norm, target, batch.next_obs, a2))
    y = np.asarray(batch.reward) + GAMMA * np.asarray(batch.discount) * (
        next_q.min(-1) - alpha * logp2
    )
    q = np.asarray(nets.critic_apply(norm, critic, batch.obs, batch.action))
    want = 0.5 * np.sum(np.mean((q - y[:, None]) ** 2, axis=0))
    got, _ = losses.sac_critic_loss(critic, nets, cfg, target, actor, norm, alpha, batch, k_crit)
    np.testing.assert_allclose(got, want, rtol=1e-4)

    a, logp = np_sample(batch.obs, k_act)
    q_pi = np.asarray(nets.critic_apply(norm, critic, batch.obs, a))
    want = np.mean(alpha * logp - q_pi.min(-1))
    got, _ = losses.sac_actor_loss(actor, nets, critic, norm, alpha, batch.obs, k_act)
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-5)

    want = -np.log(alpha) * np.mean(logp + cfg.target_entropy)
    got = losses.sac_alpha_loss(jp.log(alpha), nets, cfg, actor, norm, batch.obs, k_act)
    np.testing.assert_allclose(got, want, rtol=1e-4)


def test_td3_losses_match_numpy(loss_setup):
    s = loss_setup
    nets, norm, batch, (k_net, k_tgt, k_noise, _) = s["td3"], s["norm"], s["batch"], s["keys"]
    actor, critic = nets.init(k_net)
    target_actor, target_critic = nets.init(k_tgt)
    cfg = losses.LossConfig(GAMMA, 1.0, 0.0, target_noise=0.2, target_noise_clip=0.3)

    mode = np.tanh(np.asarray(nets.actor_apply(norm, target_actor, batch.next_obs)))
    eps = np.asarray(jax.random.normal(k_noise, mode.shape))
    a2 = np.clip(mode + np.clip(0.2 * eps, -0.3, 0.3), -1, 1)
    next_q = np.asarray(nets.critic_apply(norm, target_critic, batch.next_obs, a2))
    y = np.asarray(batch.reward) + GAMMA * np.asarray(batch.discount) * next_q.min(-1)
    q = np.asarray(nets.critic_apply(norm, critic, batch.obs, batch.action))
    want = 0.5 * np.sum(np.mean((q - y[:, None]) ** 2, axis=0))
    got, _ = losses.td3_critic_loss(
        critic, nets, cfg, target_critic, target_actor, norm, batch, k_noise
    )
    np.testing.assert_allclose(got, want, rtol=1e-4)

    a = np.tanh(np.asarray(nets.actor_apply(norm, actor, batch.obs)))
    want = -np.mean(np.asarray(nets.critic_apply(norm, critic, batch.obs, a))[:, 0])
    got = losses.deterministic_actor_loss(actor, nets, critic, norm, batch.obs)
    np.testing.assert_allclose(got, want, rtol=1e-4)


def test_prior_penalty_adds_the_pull_toward_the_zero_action(loss_setup):
    """actor_prior_weight w: the actor losses gain w * mean|min Q| * mean(a_mode^2), with
    Q's scale held constant (the gradient only pulls the action toward 0)."""
    s, w = loss_setup, 0.5
    norm, obs = s["norm"], s["batch"].obs
    k_net, _, _, k_act = s["keys"]
    for name in ("sac", "td3"):
        nets = s[name]
        actor, critic = nets.init(k_net)
        mode = np.asarray(nets.mode(nets.actor_apply(norm, actor, obs)))
        if name == "sac":
            a, _ = nets.sample(nets.actor_apply(norm, actor, obs), k_act)
            base, _ = losses.sac_actor_loss(actor, nets, critic, norm, 0.2, obs, k_act)
            got, _ = losses.sac_actor_loss(actor, nets, critic, norm, 0.2, obs, k_act, w)
        else:
            a = mode
            base = losses.deterministic_actor_loss(actor, nets, critic, norm, obs)
            got = losses.deterministic_actor_loss(actor, nets, critic, norm, obs, w)
        q = np.asarray(nets.critic_apply(norm, critic, obs, a))
        want = float(base) + w * np.mean(np.abs(q.min(-1))) * np.mean(mode**2)
        np.testing.assert_allclose(float(got), want, rtol=1e-5)
    # Q's scale is a constant: the penalty's gradient w.r.t. the action is w |Q| 2a / (B A).
    q, act = jp.asarray(np.full((4, 2), -3.0)), jp.asarray(np.linspace(-1, 1, 12).reshape(4, 3))
    grad_q, grad_a = jax.grad(losses.prior_penalty, argnums=(0, 1))(q, act, w)
    np.testing.assert_allclose(grad_q, 0.0)
    np.testing.assert_allclose(grad_a, w * 3.0 * 2.0 * np.asarray(act) / act.size, rtol=1e-6)


# ---------------------------------------------------------------- replay buffer


def test_replay_insert_wraps_around_like_a_ring():
    cap, n = 7, 3
    example = jax.tree.map(lambda x: x[0], numbered_transitions(0, 1))
    state = replay.replay_init(example, cap)
    insert = jax.jit(replay.replay_insert)
    ring = np.zeros(cap, np.float32)
    for step in range(5):
        state = insert(state, numbered_transitions(100 * step, n))
        for j in range(n):
            ring[(step * n + j) % cap] = 100 * step + j
        np.testing.assert_array_equal(state.data.reward, ring)
        np.testing.assert_array_equal(state.data.obs[:, 1], -ring)
        assert int(state.size) == min((step + 1) * n, cap)
        assert int(state.position) == ((step + 1) * n) % cap
    with pytest.raises(ValueError):
        replay.replay_insert(state, numbered_transitions(0, cap + 1))


def test_replay_sample_is_uniform_over_valid_rows():
    example = jax.tree.map(lambda x: x[0], numbered_transitions(0, 1))
    state = replay.replay_insert(replay.replay_init(example, 100), numbered_transitions(10, 4))
    batch = jax.jit(replay.replay_sample, static_argnums=2)(state, jax.random.PRNGKey(1), 4000)
    vals, counts = np.unique(np.asarray(batch.reward), return_counts=True)
    np.testing.assert_array_equal(vals, [10, 11, 12, 13])  # never an empty slot
    assert np.all(np.abs(counts / 4000 - 0.25) < 0.04)
    np.testing.assert_array_equal(batch.next_obs[:, 0], batch.reward + 0.5)  # rows stay whole


# ---------------------------------------------------------------- env wrapper


def test_truncation_bootstraps_from_final_obs_and_termination_does_not():
    num_envs, length = 4, 3
    env = wrap_env(PointMass(), num_envs, length)
    state = jax.jit(env.reset)(jax.random.split(jax.random.PRNGKey(0), num_envs))
    step = jax.jit(env.step)
    action = jp.full((num_envs, 2), 0.5)
    raw = PointMass()
    raw_state = jax.vmap(raw.reset)(jax.random.split(jax.random.PRNGKey(0), num_envs))
    for _ in range(length):
        obs = state.obs
        state = step(state, action)
        raw_state = jax.vmap(raw.step)(raw_state, action)
        tr = transition_from_step(obs, action, state)
        np.testing.assert_allclose(tr.next_obs, raw_state.obs, rtol=1e-6)
    np.testing.assert_array_equal(state.done, 1.0)
    np.testing.assert_array_equal(tr.truncation, 1.0)
    np.testing.assert_array_equal(tr.discount, 1.0)
    np.testing.assert_allclose(state.obs, state.info["first_obs"])  # auto-reset happened
    assert not np.allclose(state.obs, tr.next_obs)

    # A goal radius covering the arena terminates on the first step: discount 0.
    env = wrap_env(PointMass(goal_radius=10.0), num_envs, length)
    state = env.reset(jax.random.split(jax.random.PRNGKey(0), num_envs))
    nstate = env.step(state, action)
    tr = transition_from_step(state.obs, action, nstate)
    np.testing.assert_array_equal(tr.discount, 0.0)
    np.testing.assert_array_equal(tr.truncation, 0.0)


def test_randomization_fn_gives_each_env_its_own_system():
    num_envs = 4

    def randomize(sys, rng):
        # Env i gets max_accel = i: env 0 cannot move at all.
        del rng
        return {"max_accel": jp.arange(num_envs, dtype=jp.float32)}, {"max_accel": 0}

    env = wrap_env(PointMass(), num_envs, EPISODE, randomization_fn=randomize)
    state = env.reset(jax.random.split(jax.random.PRNGKey(0), num_envs))
    nstate = env.step(state, jp.ones((num_envs, 2)))
    speed = np.linalg.norm(np.asarray(nstate.obs[:, 2:4]), axis=-1)
    np.testing.assert_allclose(speed, np.arange(num_envs) * 0.1 * np.sqrt(2), rtol=1e-5)


# ---------------------------------------------------------------- configs


def test_presets_and_algorithm_settings():
    paper = PRESETS["paper"]
    assert paper.actor_learning_rate == paper.critic_learning_rate == 3e-4
    assert (paper.buffer_size, paper.discount, paper.alpha) == (100_000, 0.99, 0.005)
    assert paper.actor_hidden_sizes == (256, 256) and paper.actor_activation == "tanh"
    assert paper.critic_hidden_sizes == (400, 300)
    assert paper.grad_updates_per_step == 1 and paper.utd == 1.0
    fast = PRESETS["fast"]
    assert fast.alpha is None and fast.replay_ratio == 64.0
    # From scratch: standard initialisation, no pull toward any gait.
    for name in ("cpu", "fast"):
        assert PRESETS[name].actor_init_scale == 1.0 and PRESETS[name].actor_prior_weight == 0
    td3 = make_config("paper", "td3")
    assert (td3.num_critics, td3.policy_delay, td3.target_noise) == (2, 2, 0.2)
    ddpg = make_config("fast", "ddpg", batch_size=64)
    assert (ddpg.num_critics, ddpg.policy_delay, ddpg.batch_size) == (1, 1, 64)
    # The CPU budget: SAC's on the preset, twice it for the deterministic actors, and a
    # flag still wins.
    assert make_config("cpu", "sac").num_timesteps == PRESETS["cpu"].num_timesteps
    for algo in ("td3", "ddpg"):
        assert make_config("cpu", algo).num_timesteps == 2 * PRESETS["cpu"].num_timesteps
        assert make_config("cpu", algo, num_timesteps=8).num_timesteps == 8
    assert make_config("fast", "td3").num_timesteps == PRESETS["fast"].num_timesteps
    with pytest.raises(ValueError):
        OffPolicyConfig(algorithm="ppo")


# ---------------------------------------------------------------- training runs

CHUNKS, CHUNK_ITERS = 4, 500


def _toy_config(algorithm: str, **overrides):
    settings = dict(
        num_envs=16,
        episode_length=EPISODE,
        actor_hidden_sizes=(64, 64),
        critic_hidden_sizes=(64, 64),
        actor_learning_rate=1e-3,
        critic_learning_rate=1e-3,
        batch_size=128,
        buffer_size=20_000,
        learning_starts=512,
        num_eval_envs=64,
        alpha=None,
        init_alpha=0.1,
    )
    return make_config("paper", algorithm, **{**settings, **overrides})


def _random_policy_return(num_envs: int = 64) -> float:
    env = wrap_env(PointMass(), num_envs, EPISODE)

    @jax.jit
    def rollout(key):
        k_reset, k_act = jax.random.split(key)
        state = env.reset(jax.random.split(k_reset, num_envs))

        def body(carry, k):
            state, active, ret = carry
            state = env.step(state, jax.random.uniform(k, (num_envs, 2), minval=-1, maxval=1))
            return (state, active * (1 - state.done), ret + active * state.reward), None

        init = (state, jp.ones(num_envs), jp.zeros(num_envs))
        (_, _, ret), _ = jax.lax.scan(body, init, jax.random.split(k_act, EPISODE))
        return jp.mean(ret)

    return float(rollout(jax.random.PRNGKey(7)))


@pytest.fixture(scope="module")
def random_return() -> float:
    return _random_policy_return()


_RUNS: dict = {}


def _run(algorithm: str) -> dict:
    """Trains `algorithm` on the toy env for CHUNKS chunks, once per test module."""
    if algorithm in _RUNS:
        return _RUNS[algorithm]
    t0 = time.perf_counter()
    cfg = _toy_config(algorithm)
    env = PointMass()
    init_fn, train_chunk = make_train(env, cfg)
    evaluate = make_evaluator(env, networks_from_config(cfg, 6, 2), cfg)
    key = jax.random.PRNGKey(42)
    state0 = init_fn(jax.random.PRNGKey(cfg.seed))
    eval0 = float(evaluate(state0.policy_params, key)["eval/episode_reward"])
    states, metrics = [state0], []
    for _ in range(CHUNKS):
        state, m = train_chunk(states[-1], CHUNK_ITERS)
        states.append(state)
        metrics.append(jax.device_get(m))
    final = jax.device_get(evaluate(states[-1].policy_params, key))
    _RUNS[algorithm] = dict(
        cfg=cfg,
        env=env,
        states=states,
        metrics=metrics,
        eval0=eval0,
        final=final,
        cache_size=train_chunk._cache_size(),
        seconds=time.perf_counter() - t0,
    )
    return _RUNS[algorithm]


@pytest.mark.parametrize("algorithm", ["sac", "td3", "ddpg"])
def test_learns_point_mass(algorithm, random_return):
    run = _run(algorithm)
    final = float(run["final"]["eval/episode_reward"])
    print(
        f"{algorithm}: random {random_return:.1f}, init {run['eval0']:.1f}, "
        f"after {CHUNKS * CHUNK_ITERS * run['cfg'].num_envs} steps {final:.1f} "
        f"({run['seconds']:.1f} s incl. compile)"
    )
    # The learned policy accumulates at most 60 % of the random policy's distance.
    assert final > 0.6 * random_return
    assert final > run["eval0"] + 10.0
    last = run["metrics"][-1]
    assert np.isfinite(last["losses/critic"]) and np.isfinite(last["losses/actor"])
    assert "reward/distance" in last and last["charts/episodes"] > 0
    assert set(run["final"]) >= {"eval/episode_reward", "eval/episode_length"}
    assert "eval/episode_reward/distance" in run["final"]


def test_td3_delays_policy_updates():
    last = _run("td3")["metrics"][-1]
    assert last["charts/critic_updates"] == CHUNK_ITERS
    assert last["charts/actor_updates"] == CHUNK_ITERS // 2
    last = _run("ddpg")["metrics"][-1]
    assert last["charts/actor_updates"] == CHUNK_ITERS


def test_td3_single_steps_update_targets_only_with_the_actor():
    cfg = _toy_config(
        "td3", num_envs=4, learning_starts=0, actor_hidden_sizes=(8,), critic_hidden_sizes=(8,)
    )
    init_fn, train_chunk = make_train(PointMass(), cfg)
    s0 = init_fn(jax.random.PRNGKey(0))
    s1, _ = train_chunk(s0, 1)
    s2, _ = train_chunk(s1, 1)
    same = lambda a, b: all(  # noqa: E731
        np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True)
    )
    assert not same(s0.critic_params, s1.critic_params)
    assert same(s0.actor_params, s1.actor_params)
    assert same(s0.target_critic_params, s1.target_critic_params)
    assert not same(s1.actor_params, s2.actor_params)
    want = losses.polyak(s1.target_critic_params, s2.critic_params, cfg.tau)
    for x, y in zip(jax.tree.leaves(s2.target_critic_params), jax.tree.leaves(want), strict=True):
        np.testing.assert_allclose(x, y, rtol=1e-6, atol=1e-7)
    want = losses.polyak(s1.target_actor_params, s2.actor_params, cfg.tau)
    for x, y in zip(jax.tree.leaves(s2.target_actor_params), jax.tree.leaves(want), strict=True):
        np.testing.assert_allclose(x, y, rtol=1e-6, atol=1e-7)


def test_sac_deploy_average_keeps_the_actors_polyak_average():
    """With deploy_average SAC keeps tau-averaged actor params (NumPy: t' = (1 - tau) t +
    tau a after each gradient step, from t = the initial actor) and deploys them with the
    normalizer; without it the slot stays empty and the online actor is deployed."""
    cfg = _toy_config(
        "sac",
        num_envs=4,
        learning_starts=0,
        actor_hidden_sizes=(8,),
        critic_hidden_sizes=(8,),
        deploy_average=True,
        tau=0.2,
    )
    init_fn, train_chunk = make_train(PointMass(), cfg)
    s0 = init_fn(jax.random.PRNGKey(0))
    want = [np.asarray(x) for x in jax.tree.leaves(s0.actor_params)]
    s = s0
    for _ in range(3):
        s, _ = train_chunk(s, 1)  # one vectorized step, one gradient step
        actor = [np.asarray(x) for x in jax.tree.leaves(s.actor_params)]
        want = [(1 - cfg.tau) * t + cfg.tau * a for t, a in zip(want, actor, strict=True)]
    got = jax.tree.leaves(s.target_actor_params)
    for x, y in zip(got, want, strict=True):
        np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-6)
    assert not np.allclose(got[0], jax.tree.leaves(s.actor_params)[0])
    norm, deployed = s.deployed_policy_params(True)
    assert norm is s.normalizer and deployed is s.target_actor_params
    assert s.deployed_policy_params(False)[1] is s.actor_params

    plain = dataclasses.replace(cfg, deploy_average=False)
    init_plain, _ = make_train(PointMass(), plain)
    assert init_plain(jax.random.PRNGKey(0)).target_actor_params == {}
    assert PRESETS["paper"].deploy_average is False
    assert PRESETS["cpu"].deploy_average and not PRESETS["fast"].deploy_average


def test_train_chunk_compiles_once_and_keeps_types():
    run = _run("sac")
    assert run["cache_size"] == 1  # CHUNKS calls, one trace
    s0, s_end = run["states"][0], run["states"][-1]
    avals = lambda s: [(x.dtype, x.shape, x.weak_type) for x in jax.tree.leaves(s)]  # noqa: E731
    assert jax.tree.structure(s0) == jax.tree.structure(s_end)
    assert avals(s0) == avals(s_end)
    assert int(s_end.env_steps) == CHUNKS * CHUNK_ITERS * run["cfg"].num_envs


def _chunked_config(algorithm, chunks, chunk_steps, **overrides):
    """A toy config of `chunks` evaluation intervals of `chunk_steps` env steps, 16-unit nets."""
    return _toy_config(
        algorithm,
        num_timesteps=chunks * chunk_steps,
        eval_every=chunk_steps,
        actor_hidden_sizes=(16,),
        critic_hidden_sizes=(16,),
        **overrides,
    )


def test_train_driver_resumes_exactly_and_builds_policies():
    chunk_steps = 16 * 100
    cfg = _chunked_config("ddpg", 4, chunk_steps, num_eval_envs=8)
    seen, saved = [], {}
    make_policy, params, metrics = train(
        PointMass(),
        cfg,
        progress_fn=lambda step, m: seen.append(step),
        checkpoint_fn=lambda step, state: saved.update({step: jax.device_get(state)}),
    )
    assert seen == [0, 1600, 3200, 4800, 6400]
    assert sorted(saved) == [1600, 3200, 4800, 6400]
    assert {"charts/sps", "losses/critic", "reward/distance", "eval/episode_reward"} <= set(metrics)

    # N chunks == N/2 chunks, then a host copy of the state fed back to a new run.
    resumed = []
    _, params_resumed, _ = train(
        PointMass(),
        cfg,
        progress_fn=lambda step, m: resumed.append(step),
        init_state=jax.tree.map(jp.asarray, saved[3200]),
    )
    assert resumed == [4800, 6400]
    for x, y in zip(jax.tree.leaves(params_resumed), jax.tree.leaves(params), strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-5, atol=1e-6)
    final = saved[6400]
    assert int(final.env_steps) == 6400 and int(final.update_steps) > 0

    policy = make_policy(params, deterministic=True)
    obs = jp.zeros((5, 6))
    action, _ = policy(obs, jax.random.PRNGKey(0))
    assert action.shape == (5, 2) and bool(jp.all(jp.abs(action) <= 1.0))
    np.testing.assert_allclose(deterministic_policy(nets_for(cfg), params)(obs), action)
    noisy, _ = make_policy(params, deterministic=False)(obs, jax.random.PRNGKey(0))
    assert not np.allclose(noisy, action)
    assert math.isfinite(metrics["eval/episode_reward"])


def nets_for(cfg):
    return networks_from_config(cfg, PointMass().observation_size, PointMass().action_size)


def test_config_is_hashable_and_frozen():
    cfg = _toy_config("sac")
    hash(cfg)
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.num_envs = 3  # type: ignore[misc]


def test_on_step_reports_inside_each_chunk_without_changing_training():
    """With on_step the chunk runs in about on_steps_per_chunk equal parts (one compile)
    and progress comes between them (steps between the chunk ends); the parameters are
    bit-identical to one call per chunk and the chunk's metrics the same (combine_parts)."""
    chunk_steps = 16 * 40
    cfg = _chunked_config(
        "sac",
        2,
        chunk_steps,
        num_eval_envs=0,
        learning_starts=64 * 5 + 16,  # learning starts inside a part
    )
    ticks = []
    _, with_ticks, m_parts = train(
        PointMass(), cfg, on_step=lambda s: ticks.append(int(s)), on_steps_per_chunk=10
    )
    _, without, m_whole = train(PointMass(), cfg)
    inside = sorted(t for t in ticks if t % chunk_steps)
    assert inside and inside[0] < chunk_steps, ticks
    assert ticks == list(range(4 * 16, 2 * chunk_steps + 1, 4 * 16))
    for x, y in zip(jax.tree.leaves(with_ticks), jax.tree.leaves(without), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert set(m_parts) == set(m_whole)
    for key in m_whole:
        if key != "charts/sps":
            assert m_parts[key] == pytest.approx(m_whole[key], rel=1e-4, abs=1e-6), key


def test_should_stop_saves_inside_a_chunk_and_a_resume_realigns():
    """Ctrl-C's path: should_stop True after a part ends the chunk there with a checkpoint
    (a step inside the chunk) and returns; a run resumed from that state finishes the
    chunk first, so its checkpoints fall on the uninterrupted run's steps, with its
    parameters."""
    chunk_steps = 16 * 40
    cfg = _chunked_config("sac", 2, chunk_steps, num_eval_envs=0)
    ticks, saved = [], {}
    train(
        PointMass(),
        cfg,
        on_step=lambda s: ticks.append(int(s)),
        on_steps_per_chunk=10,
        checkpoint_fn=lambda step, state: saved.update({step: jax.device_get(state)}),
        should_stop=lambda: len(ticks) >= 3,
    )
    assert ticks == [64, 128, 192] and sorted(saved) == [192]
    resumed = {}
    _, params_resumed, _ = train(
        PointMass(),
        cfg,
        on_step=lambda s: None,
        on_steps_per_chunk=10,
        checkpoint_fn=lambda step, state: resumed.update({step: state}),
        init_state=jax.tree.map(jp.asarray, saved[192]),
    )
    assert sorted(resumed) == [chunk_steps, 2 * chunk_steps]
    _, params, _ = train(PointMass(), cfg)
    for x, y in zip(jax.tree.leaves(params_resumed), jax.tree.leaves(params), strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-5, atol=1e-6)


def test_progress_parts_divide_the_chunk():
    from vkhex.learn.agents.offpolicy import progress_parts

    assert progress_parts(250, 25) == 10
    assert progress_parts(100, 25) == 4
    assert progress_parts(25, 25) == 1 and progress_parts(7, 2) == 1
    assert progress_parts(40, 1) == 40
    for chunk in range(1, 60):
        for parts in (1, 3, 25):
            assert chunk % progress_parts(chunk, parts) == 0


def test_initial_exploration_std_follows_init_std():
    """SAC's pre-tanh std at init is ~init_std (the log-std output starts near 0 and is
    offset by log(init_std)); the cpu / fast presets start at EXPLORATION_STD, the paper
    preset at SB3's ~1. PPO's tanh-normal std at a zero network output is init_std
    (Brax's 0.694 when None), and its samples spread by it."""
    from vkhex.learn import ppo
    from vkhex.learn.agents.config import EXPLORATION_STD

    obs = jp.asarray(_rng(7).normal(size=(256, OBS)), jp.float32)
    stds = {}
    for preset in ("paper", "cpu", "fast"):
        cfg = make_config(
            preset,
            "sac",
            actor_hidden_sizes=(16,),
            critic_hidden_sizes=(8,),
            periodic_entries=(),  # the toy's 3 actions have no offsets
        )
        nets = networks_from_config(cfg, OBS, A)
        actor, _ = nets.init(jax.random.PRNGKey(0))
        _, log_std = nets.gaussian(nets.actor.apply(actor, obs))
        stds[preset] = float(np.exp(np.median(np.asarray(log_std))))
    assert stds["cpu"] == pytest.approx(EXPLORATION_STD, rel=0.35)
    assert stds["fast"] == pytest.approx(EXPLORATION_STD, rel=0.35)
    assert stds["paper"] == pytest.approx(1.0, rel=0.35)

    zero = jp.zeros((1, 2 * A))
    for init_std, want in ((None, np.log(2.0) + 0.001), (EXPLORATION_STD, EXPLORATION_STD)):
        cfg = ppo.PPOConfig(policy_hidden_sizes=(8,), value_hidden_sizes=(8,), init_std=init_std)
        dist = ppo.make_networks(cfg, OBS, A).parametric_action_distribution
        assert float(dist.create_dist(zero).scale[0, 0]) == pytest.approx(want, rel=1e-5)
        zeros = jp.zeros((4096, 2 * A))
        pre = dist.sample_no_postprocessing(zeros, jax.random.PRNGKey(1))
        assert float(np.std(np.asarray(pre))) == pytest.approx(want, rel=0.05)
    assert ppo.PRESETS["fast"].init_std == ppo.PRESETS["cpu"].init_std == EXPLORATION_STD
    assert ppo.PRESETS["paper"].init_std is None
    # The smoothness term: on in the from-scratch presets, off in the paper's.
    assert ppo.PRESETS["fast"].smoothness_weight == ppo.PRESETS["cpu"].smoothness_weight
    assert ppo.PRESETS["cpu"].smoothness_weight == ppo.SMOOTHNESS_WEIGHT > 0
    assert ppo.PRESETS["paper"].smoothness_weight == 0
    # Brax's evaluator: off in `fast` only (time to a gait; training is the same).
    assert not ppo.PRESETS["fast"].run_evals
    assert ppo.PRESETS["cpu"].run_evals and ppo.PRESETS["paper"].run_evals


def test_ppo_periodic_distribution_wraps_and_caps_entropy():
    """PPO with periodic entries: postprocessed actions are wraps of the raw Gaussian
    samples there (tanh elsewhere), log_prob drops the tanh Jacobian on them, and a
    periodic entry's entropy stops at log 2 (uniform on the circle) however wide."""
    from brax.training import distribution

    from vkhex.learn import ppo

    cfg = ppo.PPOConfig(
        policy_hidden_sizes=(8,), value_hidden_sizes=(8,), init_std=0.3, periodic_entries=(1,)
    )
    dist = ppo.make_networks(cfg, OBS, A).parametric_action_distribution
    params = jp.asarray(_rng(11).normal(size=(512, 2 * A)), jp.float32)
    raw = dist.sample_no_postprocessing(params, jax.random.PRNGKey(2))
    act = np.asarray(dist.postprocess(raw))
    raw = np.asarray(raw)
    np.testing.assert_allclose(act[:, 1], (raw[:, 1] + 1) % 2 - 1, atol=1e-6)
    np.testing.assert_allclose(act[:, [0, 2]], np.tanh(raw[:, [0, 2]]), atol=1e-6)
    plain = distribution.NormalTanhDistribution(A, var_scale=0.3 / ppo.BRAX_INIT_STD)
    tanh_ldj = distribution.TanhBijector().forward_log_det_jacobian(jp.asarray(raw[:, 1]))
    got = np.asarray(dist.log_prob(params, jp.asarray(raw)))
    want = np.asarray(plain.log_prob(params, jp.asarray(raw))) + np.asarray(tanh_ldj)
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4)
    wide = jp.zeros((1, 2 * A)).at[0, A + 1].set(50.0)  # a huge std on entry 1
    narrow = jp.zeros((1, 2 * A))
    key = jax.random.PRNGKey(3)
    gain = float(dist.entropy(wide, key)[0] - dist.entropy(narrow, key)[0])
    cap = np.log(2.0) - float(dist.create_dist(narrow).entropy()[0, 1])
    assert gain == pytest.approx(cap, rel=1e-4)


@pytest.mark.parametrize("rho", [0.0, 0.9])
def test_exploration_noise_is_an_ar1_process_with_unit_variance(rho):
    """exploration_correlation rho: each env's exploration noise follows eps' = rho eps +
    sqrt(1 - rho^2) z (lag-1 autocorrelation rho, variance 1), and the behaviour action is
    TD3's clip(tanh(actor) + sigma eps) of that noise."""
    cfg = _toy_config(
        "td3",
        num_envs=64,
        learning_starts=0,
        buffer_size=64 * 200,
        actor_hidden_sizes=(8,),
        critic_hidden_sizes=(8,),
        exploration_correlation=rho,
    )
    env = PointMass()
    init_fn, train_chunk = make_train(env, cfg)
    s0 = init_fn(jax.random.PRNGKey(0))
    s1, _ = train_chunk(s0, 1)
    nets = networks_from_config(cfg, 6, 2)
    first = np.asarray(s1.buffer.data.action[0])
    out = nets.actor_apply(s0.normalizer, s0.actor_params, s0.env_state.obs)
    want = np.clip(np.tanh(np.asarray(out)) + cfg.exploration_noise * s1.explore_noise, -1, 1)
    np.testing.assert_allclose(first, want, rtol=1e-5, atol=1e-6)
    eps, state = [], s1
    for _ in range(150):
        state, _ = train_chunk(state, 1)
        eps.append(np.asarray(state.explore_noise))
    eps = np.stack(eps)  # [T, envs, A]
    lag1 = np.mean(eps[1:] * eps[:-1]) / np.mean(eps * eps)
    assert lag1 == pytest.approx(rho, abs=0.05)
    assert np.var(eps) == pytest.approx(1.0, rel=0.1)
    with pytest.raises(ValueError, match="exploration_correlation"):
        make_train(env, dataclasses.replace(cfg, exploration_correlation=1.0))
