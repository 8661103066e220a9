"""The four training entry points: --help, tiny runs that checkpoint and reload, resume.

The tiny runs compile a full trainer each (about a minute apiece on 2 CPU cores), so
they are `slow`; --help and the argument parsing are fast.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import subprocess
import sys

import ml_collections
import numpy as np
import pytest

from vkhex import layout
from vkhex.learn import experiment, policy

ALGOS = ("sac", "td3", "ddpg", "ppo")
# 70 ticks in the paper preset (a decision per tick), one gait-cycle decision in cpu.
TINY_ENV = ["--env.episode_seconds=0.7"]
TINY = {
    "sac": [
        "--preset",
        "paper",
        "--num_envs",
        "4",
        # 10 iterations of 4 envs, a checkpoint every 5: each iteration is a decision of
        # up to 175 physics steps, the runs' largest cost after the compiles.
        "--num_timesteps",
        "40",
        "--eval_every",
        "20",
        "--agent.learning_starts=8",
        "--agent.batch_size=16",
        "--agent.grad_updates_per_step=1",
        "--agent.num_eval_envs=2",
    ],
    "ppo": [
        "--preset",
        "cpu",
        "--num_envs",
        "8",
        # Two epochs of one training step of 4 x 2 x 4 = 32 decisions (8 envs, a decision
        # 350 physics steps at -O0), an evaluation before, between and after them, so
        # the test below sees the epoch's and the unroll's compiles serve every call; one
        # epoch ran 5-10 s shorter (2026-12-25), 256 decisions another 30 s (2026-12-23,
        # 2-core CPU).
        "--num_timesteps",
        "64",
        "--agent.num_evals=3",
        # Every evaluation (the preset skips the step-0 one).
        "--agent.eval_at_start=True",
        "--agent.num_eval_envs=2",
        "--agent.batch_size=4",
        "--agent.num_minibatches=2",
        "--agent.unroll_length=4",
    ],
}
TINY["td3"] = TINY["ddpg"] = TINY["sac"]


@pytest.mark.parametrize("algo", ALGOS)
def test_help(algo):
    out = subprocess.run(
        [sys.executable, "-m", f"train.{algo}", "--help"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    for flag in ("--num_envs", "--num_timesteps", "--seed", "--out", "--preset", "--resume"):
        assert flag in out.stdout
    assert "--env.KEY=VALUE" in out.stdout


def test_backend_tunes_the_gc_for_tracing():
    """cli.backend, once the trainer's imports are done, freezes the objects alive and sets
    compiles.GC_THRESHOLDS (the trainers' tracing; compiles.fewer_gc_passes)."""
    import gc

    from vkhex.learn import cli, compiles

    before = gc.get_threshold()
    gc.set_threshold(700, 10, 10)
    try:
        for algo in ("ppo", "sac"):
            gc.set_threshold(700, 10, 10)
            cli.backend(algo)
            assert gc.get_threshold() == compiles.GC_THRESHOLDS
            assert gc.get_freeze_count() > 0
    finally:
        gc.set_threshold(*before)


def test_env_overrides_parse_and_reject_typos():
    args = experiment.parse_args(
        "sac",
        ["--env.reward.vel_k=4", "--env.push.enabled", "False", "--agent.batch_size=8"],
        ("paper",),
    )
    assert args.env_overrides == (("reward.vel_k", 4), ("push.enabled", False))
    assert args.agent_overrides == (("batch_size", 8),)
    from vkhex.sim import env as vkenv

    cfg = experiment.apply_overrides(vkenv.default_config(), args.env_overrides)
    assert cfg.reward.vel_k == 4.0 and isinstance(cfg.reward.vel_k, float)
    assert cfg.push.enabled is False
    with pytest.raises(experiment.UsageError, match="did you mean 'vel_k'"):
        experiment.apply_overrides(vkenv.default_config(), (("reward.vel_kk", 1.0),))
    # None is a setting for the keys whose None means something (the paper's per-tick
    # decisions), and refused for a plain number.
    cfg = experiment.apply_overrides(vkenv.default_config(), (("decision.cycles", None),))
    assert cfg.decision.cycles is None and vkenv.decision_ticks(cfg) == 1
    with pytest.raises(experiment.UsageError, match="expected a number"):
        experiment.apply_overrides(vkenv.default_config(), (("reward.vel_sigma", None),))
    paper = experiment.apply_overrides(
        vkenv.default_config(), experiment.preset_env_overrides("paper")
    )
    assert paper.reward.vel_kernel == "gauss" and paper.obs.planner_state is False
    # The paper's five free offsets; the default task spaces them by the duty.
    assert paper.gait.offset_basis == "legs"
    assert vkenv.default_config().gait.offset_basis == "spaced"


def _train(algo, out, *extra, env=None):
    cmd = [sys.executable, "-m", f"train.{algo}", *TINY[algo], *TINY_ENV, "--out", str(out), *extra]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=900, env=env)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-4000:]
    return res


# The module's one tiny SAC run: the cpu preset with the gait prior option (off by default
# since issue 12), so that its zero action walks for the track test, and 5 checkpoints kept.
# TD3 and DDPG run the paper preset, so both presets reach a trainer.
SAC_TINY = [
    "--preset",
    "cpu",
    "--keep_checkpoints",
    "5",
    "--env.gait.offset_basis=legs",  # the prior's offsets are the paper's five
    "--env.gait.step_residual=0.05",
    "--env.gait.offset_prior=tripod",
]


@pytest.fixture(scope="module")
def sac_interrupted(tmp_path_factory):
    """The module's one tiny SAC run, made the way the Ctrl-C test needs: SIGINT during
    its first compile, then ``--resume`` trains it afresh to the end. Returns (run dir,
    the interrupted process (returncode, stdout, stderr), the resume's result). The
    reload and track tests read the run, the resume test continues a copy of it; one
    trainer run serves all four (they share a work unit in tests/conftest.py)."""
    import signal
    import time

    run = tmp_path_factory.mktemp("sac_tiny") / "sac"
    cmd = [sys.executable, "-m", "train.sac", *TINY["sac"], *SAC_TINY, *TINY_ENV, "--out", str(run)]
    # A cache of its own: with the session's, another module's compiles could put the
    # run past its first checkpoint within the 2 s.
    env = {**os.environ, "VKHEX_COMPILE_CACHE": str(run.parent / "cache")}
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    for line in proc.stdout:
        if "compiling" in line:
            break
    time.sleep(2.0)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    resumed = _train("sac", run, *SAC_TINY, "--resume", str(run))
    return run, (proc.returncode, out, err), resumed


@pytest.fixture(scope="module")
def sac_tiny(sac_interrupted):
    """The finished tiny SAC run (cpu preset + gait prior flags, 40 steps, 3 checkpoints)."""
    return sac_interrupted[0]


@pytest.mark.slow
@pytest.mark.parametrize("algo", ALGOS)
def test_tiny_run_checkpoints_and_reloads(algo, tmp_path, request):
    if algo == "sac":
        run = request.getfixturevalue("sac_tiny")
    else:
        run = tmp_path / algo
        compile_log = tmp_path / "compiles.jsonl"
        env = None
        if algo == "ppo":
            # A compile cache of its own, so that a program compiled twice in this run
            # (the same HLO traced again for inputs of another form) reads as a cache hit.
            env = {
                **os.environ,
                "VKHEX_COMPILE_LOG": str(compile_log),
                "VKHEX_COMPILE_CACHE": str(tmp_path / "cache"),
            }
        res = _train(algo, run, env=env)
    if algo == "ppo":
        # Brax's evaluation unroll, the largest program, compiles once for the three
        # evaluations (it compiled again at the second before ppo._one_evaluation_compile),
        # and its pmapped training epoch once for the two epochs (lowered and compiled
        # again at the second before ppo._device_put_replicated took pmap's output form).
        log = res.stdout + res.stderr
        assert log.count("compiled jit(generate_eval_unroll)") == 1, log[-3000:]
        rows = [json.loads(line) for line in compile_log.open()]
        again = [r for r in rows if r["phase"] == "xla" and r["cached"]]
        assert not again, again
        # The cpu preset's smoothness term ran in the loss (it logs the mode's change).
        rows = [json.loads(line) for line in (run / "metrics.jsonl").open()]
        assert any("training/mode_change" in r for r in rows), rows
    record = json.loads((run / "config.json").read_text())
    assert record["algorithm"] == algo
    assert (run / "metrics.jsonl").read_text().strip()
    if algo != "ppo":
        # The checkpoint's policy is the actor's Polyak average with deploy_average (the
        # cpu preset: this SAC run), the online actor without it (the paper preset: TD3 /
        # DDPG here), read from the same checkpoint's training state.
        import jax
        import orbax.checkpoint as ocp

        newest = max((run / "checkpoints").iterdir(), key=lambda p: int(p.name))
        with ocp.PyTreeCheckpointer() as raw:
            saved = raw.restore(newest / "policy")[1]
            state = raw.restore(newest / "state")
        deployed = record["agent"]["deploy_average"]
        assert deployed == (algo == "sac")
        want = state["target_actor_params" if deployed else "actor_params"]
        other = state["actor_params" if deployed else "target_actor_params"]
        saved, want, other = (jax.tree.leaves(t) for t in (saved, want, other))
        for x, y in zip(saved, want, strict=True):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
        assert not all(np.array_equal(x, y) for x, y in zip(saved, other, strict=True))
    pi = policy.load_policy(run)
    obs_size = layout.size(layout.obs_layout_for(record["env"]))
    assert obs_size == (17 if record["preset"] == "paper" else 53)
    obs = np.random.default_rng(0).normal(size=(5, obs_size)).astype(np.float32)
    act = np.asarray(pi(obs))
    assert act.shape == (5, layout.ACTION_SIZE)
    assert np.all(np.isfinite(act)) and np.all(np.abs(act) <= 1.0)


@pytest.mark.slow
def test_sac_resume_continues_from_saved_step(sac_tiny, tmp_path):
    """Resume after a kill that left a metrics row past the last checkpoint (as kill -9
    between a report and its save does): no step is logged twice and wall/seconds goes
    on from the run's time at the checkpoint instead of restarting at 0."""
    run = tmp_path / "sac"
    shutil.copytree(sac_tiny, run)  # a finished tiny run, as _train("sac", run) leaves it
    rows = [json.loads(line) for line in (run / "metrics.jsonl").open()]
    with (run / "metrics.jsonl").open("a") as f:
        f.write(json.dumps({"step": 60, "wall/seconds": 1.0}) + "\n")
    # 20 more decisions (one evaluation interval): 40 more ran 2-6 s longer (45.4 / 46.5 s
    # against 39.8 / 44.3 s, resumes of the tiny run with a warm cache, 2026-12-24).
    res = _train("sac", run, *SAC_TINY, "--resume", str(run), "--num_timesteps", "60")
    assert "resumed from env step 40" in res.stdout
    assert "dropped 1 rows past env step 40" in res.stdout
    after = [json.loads(line) for line in (run / "metrics.jsonl").open()]
    steps = [r["step"] for r in after]
    assert steps == sorted(set(steps)) and steps[-1] == 60, steps
    assert after[: len(rows)] == rows
    walls = [r["wall/seconds"] for r in after]
    assert walls == sorted(walls) and walls[len(rows)] > walls[len(rows) - 1], walls
    refused = subprocess.run(
        [sys.executable, "-m", "train.sac", *TINY["sac"], "--out", str(run)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert refused.returncode == 2 and "already holds a run" in refused.stderr


@pytest.mark.slow
def test_ctrl_c_during_the_first_compile_exits_130_and_the_run_resumes(sac_interrupted):
    """SIGINT while XLA compiles used to crash the process (exit 139) and leave a run that
    could not be resumed; now it exits 130 at once, keeping config.json, and a resume
    starts the run afresh (sac_interrupted: the module's tiny run is made this way)."""
    run, (returncode, out, err), resumed = sac_interrupted
    assert returncode == 130, err[-2000:]
    assert "interrupted:" in err and "no checkpoint yet" in err and "--resume" in err
    assert "done" not in out
    assert "no checkpoint yet: starting it afresh" in resumed.stdout
    steps = [json.loads(line)["step"] for line in (run / "metrics.jsonl").open()]
    assert steps == [0, 20, 40], steps


def test_ppo_privileged_policy_item_runs_on_the_plain_observation():
    """With a privileged critic PPO saves (the "state" normalizer, policy params); the
    network load_policy builds for 17-D input then acts exactly as the dict policy."""
    import jax
    import jax.numpy as jp
    from brax.training.acme import running_statistics
    from brax.training.agents.ppo import networks as ppo_networks

    from vkhex.learn import ppo

    cfg = ppo.PPOConfig(policy_hidden_sizes=(8,), value_hidden_sizes=(8,))
    sizes = {"state": (layout.OBS_SIZE,), "privileged_state": (40,)}
    nets = ppo.make_networks(cfg, sizes, layout.ACTION_SIZE)
    rng = np.random.default_rng(3)
    batch = {k: jp.asarray(rng.normal(1.0, 2.0, (64, *v)), jp.float32) for k, v in sizes.items()}
    normalizer = running_statistics.update(
        running_statistics.init_state({k: jp.zeros(v) for k, v in sizes.items()}), batch
    )
    params = (normalizer, nets.policy_network.init(jax.random.PRNGKey(0)))
    full = ppo_networks.make_inference_fn(nets)(params, deterministic=True)
    want = full({k: v[:5] for k, v in batch.items()}, jax.random.PRNGKey(0))[0]

    item = ppo._policy_item(params)
    assert item[0].mean.shape == (layout.OBS_SIZE,)
    record = {"agent": dataclasses.asdict(cfg)}
    plain, like = ppo.policy_like(record, layout.OBS_SIZE, layout.ACTION_SIZE)
    assert jax.tree.structure(like) == jax.tree.structure(item)
    got = ppo.deterministic_policy(plain, item)(batch["state"][:5])
    np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-5, atol=1e-6)


def test_ppo_extra_losses_add_their_terms_and_are_swapped_in_only_while_training():
    """prior_loss = Brax's loss + w mean(tanh(loc)^2) (loc = the policy's pre-tanh mean),
    std_ceiling_loss = Brax's loss + w mean(sum relu(log(std / c))^2) (std the pre-tanh
    std), both computed here with NumPy from the network's raw output, each with a
    gradient into the policy; _loss_with_terms replaces Brax's compute_ppo_loss only
    inside its block."""
    import types

    import jax
    import jax.numpy as jp
    from brax.training.acme import running_statistics
    from brax.training.agents.ppo import losses as ppo_losses

    from vkhex.learn import ppo

    cfg = ppo.PPOConfig(policy_hidden_sizes=(8,), value_hidden_sizes=(8,))
    nets = ppo.make_networks(cfg, layout.OBS_SIZE, layout.ACTION_SIZE)
    rng = np.random.default_rng(4)
    obs = jp.asarray(rng.normal(0.5, 2.0, (3, 5, layout.OBS_SIZE)), jp.float32)
    normalizer = running_statistics.update(
        running_statistics.init_state(jp.zeros(layout.OBS_SIZE)), obs
    )
    params = ppo_losses.PPONetworkParams(
        policy=nets.policy_network.init(jax.random.PRNGKey(1)),
        value=nets.value_network.init(jax.random.PRNGKey(2)),
    )
    data = types.SimpleNamespace(observation=obs)

    def base(params, normalizer_params, data, rng, ppo_network, **kwargs):
        return jp.float32(2.0), {"policy_loss": jp.float32(2.0)}

    w = 0.7
    total, metrics = ppo.prior_loss(base, w)(params, normalizer, data, None, nets, entropy_cost=0.1)
    logits = np.asarray(nets.policy_network.apply(normalizer, params.policy, obs))
    want = w * np.mean(np.tanh(logits[..., : layout.ACTION_SIZE]) ** 2)
    assert float(metrics["prior_loss"]) == pytest.approx(want, rel=1e-5)
    assert float(total) == pytest.approx(2.0 + want, rel=1e-5)
    grad = jax.grad(
        lambda pp: ppo.prior_loss(base, w)(params.replace(policy=pp), normalizer, data, None, nets)[
            0
        ]
    )(params.policy)
    assert any(float(jp.abs(g).max()) > 0 for g in jax.tree.leaves(grad))

    # The std ceiling: the pre-tanh std is (softplus(raw) + 0.001) * 0.3 / 0.694 (Brax's
    # tanh-normal scaled to start at init_std; the same parameters as above). A ceiling at
    # the batch's median std puts about half the entries above it.
    cfg = dataclasses.replace(cfg, init_std=0.3, periodic_entries=(1, 2))
    nets = ppo.make_networks(cfg, layout.OBS_SIZE, layout.ACTION_SIZE)
    raw = logits[..., layout.ACTION_SIZE :]
    std = (np.log1p(np.exp(raw)) + 0.001) * 0.3 / ppo.BRAX_INIT_STD
    ceiling = float(np.median(std))
    excess = np.maximum(np.log(std / ceiling), 0.0)
    assert 0 < np.count_nonzero(excess) < excess.size
    want = 3.0 * np.mean(np.sum(excess**2, axis=-1))
    loss = ppo.std_ceiling_loss(base, ceiling, 3.0)
    total, metrics = loss(params, normalizer, data, None, nets)
    assert float(metrics["std_ceiling_loss"]) == pytest.approx(want, rel=1e-4)
    assert float(metrics["policy_std"]) == pytest.approx(np.mean(std), rel=1e-5)
    assert float(total) == pytest.approx(2.0 + want, rel=1e-4)
    grad = jax.grad(lambda pp: loss(params.replace(policy=pp), normalizer, data, None, nets)[0])(
        params.policy
    )
    assert any(float(jp.abs(g).max()) > 0 for g in jax.tree.leaves(grad))
    # A ceiling above every std adds nothing.
    total, metrics = ppo.std_ceiling_loss(base, float(std.max()) * 1.01, 3.0)(
        params, normalizer, data, None, nets
    )
    assert float(metrics["std_ceiling_loss"]) == 0.0 and float(total) == 2.0

    original = ppo_losses.compute_ppo_loss
    for extra in ({"actor_prior_weight": w}, {"std_ceiling": 0.3}):
        with ppo._loss_with_terms(dataclasses.replace(cfg, **extra)):
            assert ppo_losses.compute_ppo_loss is not original
        assert ppo_losses.compute_ppo_loss is original
    with pytest.raises(ValueError, match="std_ceiling"):
        with ppo._loss_with_terms(dataclasses.replace(cfg, std_ceiling=0.0)):
            pass
    assert ppo_losses.compute_ppo_loss is original


def test_ppo_smoothness_loss_is_the_masked_mean_change_of_the_mode_action():
    """smoothness_loss = Brax's loss + w sum_t m_t sum_j d_tj^2 / sum_t m_t, d the change
    of the mode action (tanh of the pre-tanh mean; the mean wrapped onto [-1, 1) on the
    periodic entries) from observation to next observation, the short way round on the
    periodic entries, m = discount * (1 - truncation) * [the command held from the
    observation to the next]; computed here with NumPy from the
    network's raw outputs, with a gradient into the policy; swapped in by
    _loss_with_terms only while its weight is positive, refused when negative."""
    import types

    import jax
    import jax.numpy as jp
    from brax.training.acme import running_statistics
    from brax.training.agents.ppo import losses as ppo_losses

    from vkhex.learn import ppo

    cfg = ppo.PPOConfig(
        policy_hidden_sizes=(8,), value_hidden_sizes=(8,), init_std=0.3, periodic_entries=(1, 2)
    )
    nets = ppo.make_networks(cfg, layout.OBS_SIZE, layout.ACTION_SIZE)
    rng = np.random.default_rng(5)
    shape = (4, 6, layout.OBS_SIZE)
    obs = jp.asarray(rng.normal(0.5, 2.0, shape), jp.float32)
    next_obs = jp.asarray(rng.normal(0.5, 2.0, shape), jp.float32)
    discount = np.ones(shape[:2], np.float32)
    truncation = np.zeros(shape[:2], np.float32)
    discount[0, 1] = discount[2, 5] = 0.0  # terminations
    truncation[1, 3] = 1.0  # a time limit (discount stays 1 there in Brax's data)
    # The command held from each observation to the next but at three pairs (a redraw).
    command = layout.slices(layout.OBS_LAYOUT)["target_vel"]
    next_obs = next_obs.at[..., command].set(obs[..., command])
    changed = [(0, 4), (3, 0), (3, 2)]
    for i, j in changed:
        next_obs = next_obs.at[i, j, command.start].add(0.1)
    normalizer = running_statistics.update(
        running_statistics.init_state(jp.zeros(layout.OBS_SIZE)), obs
    )
    params = ppo_losses.PPONetworkParams(
        policy=nets.policy_network.init(jax.random.PRNGKey(1)),
        value=nets.value_network.init(jax.random.PRNGKey(2)),
    )
    # Scale the last layer up so that the means spread over several periods and the
    # wrap at the seam matters.
    params = params.replace(policy=jax.tree.map(lambda x: 8.0 * x, params.policy))
    data = types.SimpleNamespace(
        observation=obs,
        next_observation=next_obs,
        discount=jp.asarray(discount),
        extras={"state_extras": {"truncation": jp.asarray(truncation)}},
    )

    def base(params, normalizer_params, data, rng, ppo_network, **kwargs):
        return jp.float32(2.0), {"policy_loss": jp.float32(2.0)}

    def np_mode(o):
        loc = np.asarray(nets.policy_network.apply(normalizer, params.policy, o), np.float64)
        loc = loc[..., : layout.ACTION_SIZE]
        wrapped = np.mod(loc + 1.0, 2.0) - 1.0
        return np.where(np.isin(np.arange(layout.ACTION_SIZE), (1, 2)), wrapped, np.tanh(loc))

    d = np_mode(next_obs) - np_mode(obs)
    d[..., 1:3] = np.mod(d[..., 1:3] + 1.0, 2.0) - 1.0
    assert np.abs(np_mode(obs)[..., 1:3]).max() > 0.5  # the means do reach the seam region
    held = np.ones(shape[:2], np.float32)
    for i, j in changed:
        held[i, j] = 0.0
    np.testing.assert_array_equal(np.asarray(ppo.held_command(obs, next_obs)), held)
    # A privileged critic's dict observation: read at the policy's "state".
    as_dict = [{"state": o, "privileged_state": -o} for o in (obs, next_obs)]
    np.testing.assert_array_equal(np.asarray(ppo.held_command(*as_dict)), held)
    keep = discount * (1.0 - truncation) * held
    want_change = np.sum(keep * np.sum(d**2, axis=-1)) / keep.sum()
    w = 0.4
    loss = ppo.smoothness_loss(base, w, (1, 2))
    total, metrics = loss(params, normalizer, data, None, nets)
    assert float(metrics["mode_change"]) == pytest.approx(want_change, rel=1e-4)
    assert float(metrics["smoothness_loss"]) == pytest.approx(w * want_change, rel=1e-4)
    assert float(total) == pytest.approx(2.0 + w * want_change, rel=1e-4)
    # The same observation twice: no change, whatever the params.
    same = types.SimpleNamespace(**{**vars(data), "next_observation": obs})
    assert float(loss(params, normalizer, same, None, nets)[1]["mode_change"]) == 0.0
    grad = jax.grad(lambda pp: loss(params.replace(policy=pp), normalizer, data, None, nets)[0])(
        params.policy
    )
    assert any(float(jp.abs(g).max()) > 0 for g in jax.tree.leaves(grad))

    original = ppo_losses.compute_ppo_loss
    with ppo._loss_with_terms(dataclasses.replace(cfg, smoothness_weight=w)):
        assert ppo_losses.compute_ppo_loss is not original
    assert ppo_losses.compute_ppo_loss is original
    with pytest.raises(ValueError, match="smoothness_weight"):
        with ppo._loss_with_terms(dataclasses.replace(cfg, smoothness_weight=-1.0)):
            pass


def test_ppo_rollout_metrics_are_the_batch_reward_and_fall_rate_and_always_logged():
    """rollout_metrics: the batch's mean reward per decision and the fraction of its
    transitions that end in a termination (discount 0, not a truncation), against NumPy;
    _loss_with_terms logs them with every preset (no penalty: the loss is Brax's)."""
    import types

    import jax.numpy as jp
    from brax.training.agents.ppo import losses as ppo_losses

    from vkhex.learn import ppo

    rng = np.random.default_rng(6)
    reward = rng.normal(1.0, 2.0, (4, 6)).astype(np.float32)
    discount = np.ones((4, 6), np.float32)
    truncation = np.zeros((4, 6), np.float32)
    discount[0, 1] = discount[2, 5] = discount[3, 3] = 0.0  # episode ends
    truncation[3, 3] = 1.0  # that one the time limit (Brax: discount 0, truncation 1)
    data = types.SimpleNamespace(
        reward=jp.asarray(reward),
        discount=jp.asarray(discount),
        extras={"state_extras": {"truncation": jp.asarray(truncation)}},
        observation=jp.zeros((4, 6, layout.OBS_SIZE)),
    )
    m = ppo.rollout_metrics(data)
    assert float(m["rollout_reward"]) == pytest.approx(float(np.mean(reward)), rel=1e-6)
    assert float(m["rollout_fall"]) == pytest.approx(2 / 24, rel=1e-6)

    original = ppo_losses.compute_ppo_loss

    def base(params, normalizer_params, data, rng, ppo_network, **kwargs):
        return jp.float32(2.0), {"policy_loss": jp.float32(2.0)}

    cfg = ppo.PPOConfig(policy_hidden_sizes=(8,), value_hidden_sizes=(8,))
    nets = ppo.make_networks(cfg, layout.OBS_SIZE, layout.ACTION_SIZE)
    import jax
    from brax.training.acme import running_statistics

    params = ppo_losses.PPONetworkParams(
        policy=nets.policy_network.init(jax.random.PRNGKey(1)),
        value=nets.value_network.init(jax.random.PRNGKey(2)),
    )
    normalizer = running_statistics.init_state(jp.zeros(layout.OBS_SIZE))
    ppo_losses.compute_ppo_loss = base
    try:
        with ppo._loss_with_terms(cfg):  # the paper's loss: no extra term set
            total, metrics = ppo_losses.compute_ppo_loss(params, normalizer, data, None, nets)
        assert ppo_losses.compute_ppo_loss is base
    finally:
        ppo_losses.compute_ppo_loss = original
    assert float(total) == 2.0
    assert float(metrics["rollout_fall"]) == pytest.approx(2 / 24, rel=1e-6)
    assert float(metrics["rollout_reward"]) == pytest.approx(float(np.mean(reward)), rel=1e-6)


def test_ppo_run_evals_false_reaches_brax_and_builds_no_evaluator(monkeypatch):
    """``run_evals`` is handed to Brax's train, and with False Brax's evaluator (whose
    constructor compiles and runs a reset of the evaluation envs) is replaced, while
    Brax trains, by one that builds nothing and refuses to evaluate; Brax's own is back
    afterwards and in a run with evaluations."""
    import types

    from brax.training import acting
    from brax.training.agents.ppo import train as brax_ppo

    from vkhex.learn import ppo
    from vkhex.sim import env as vkenv

    seen = []

    def fake_train(**kwargs):
        seen.append((kwargs["run_evals"], acting.Evaluator))
        evaluator = acting.Evaluator(None, None, num_eval_envs=2, episode_length=3)
        if not kwargs["run_evals"]:
            with pytest.raises(AssertionError, match="run_evals=False"):
                evaluator.run_evaluation({}, {})

    monkeypatch.setattr(brax_ppo, "train", fake_train)
    monkeypatch.setattr(acting.Evaluator, "__init__", lambda self, *a, **k: None)
    original = acting.Evaluator
    for preset in ("fast", "cpu"):
        ctx = types.SimpleNamespace(
            agent_config=ppo.PRESETS[preset],
            env_config=vkenv.default_config(),
            resume_dir=None,
            begin=lambda total, start: None,
        )
        ppo.train(ctx)
        assert acting.Evaluator is original
    assert seen == [(False, ppo._NoEvaluator), (True, original)]


def test_ppo_replicated_training_state_has_the_pmapped_epochs_output_form():
    """The jax.device_put_replicated shim puts Brax's training state in the form Brax's
    pmapped epoch returns it (a mesh axis named after its pmap axis, strong types), so
    the epoch is lowered once for its first call and every later one; put on a mesh axis
    of another name (the shim before), it was lowered again at the second call."""
    import jax
    import jax.numpy as jp
    from brax.training.agents.ppo import train as brax_ppo

    from vkhex.learn import compiles, ppo

    def epoch_lowerings(put) -> int:
        epoch = jax.pmap(
            lambda s: jax.tree.map(lambda a: a + 1, s), axis_name=brax_ppo._PMAP_AXIS_NAME
        )
        state = {"count": jp.asarray(0), "w": jp.ones((3,)), "scale": 0.5}
        state = put(state, jax.local_devices())
        watch = compiles.CompileWatch().start()
        try:
            epoch(epoch(epoch(state)))
        finally:
            watch.stop()
        # pmap compiles its function as jit(_fun), Brax's training epoch included.
        return sum(1 for c in watch.done if c.name == "jit(_fun)")

    assert epoch_lowerings(ppo._device_put_replicated) == 1

    def other_axis(x, devices):
        mesh = jax.sharding.Mesh(np.array(devices), ("devices",))
        sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("devices"))
        return jax.tree.map(
            lambda a: jax.device_put(jp.broadcast_to(jp.asarray(a), (1, *jp.shape(a))), sharding),
            x,
        )

    assert epoch_lowerings(other_axis) == 2


def test_ppo_wrapped_likelihood_is_the_wrapped_normal_on_the_circle():
    """With wrapped_likelihood, PPO's log_prob on the periodic entries is the wrapped
    normal's density (NumPy, 41 periods summed), integrates to 1 over the circle, is the
    same for the mean or the sample a whole period away, and leaves the tanh entries as
    Brax's tanh-normal has them."""
    import jax.numpy as jp

    from vkhex.learn import ppo

    A = layout.ACTION_SIZE
    cfg = ppo.PPOConfig(init_std=0.3, periodic_entries=(1, 2), wrapped_likelihood=True)
    wrapped = ppo.make_networks(cfg, layout.OBS_SIZE, A).parametric_action_distribution
    plain = ppo.make_networks(
        dataclasses.replace(cfg, wrapped_likelihood=False), layout.OBS_SIZE, A
    ).parametric_action_distribution
    rng = np.random.default_rng(7)
    logits = rng.normal(0.0, 1.5, (64, 2 * A)).astype(np.float32)
    logits[:, 1:3] *= 4  # raw means a few periods out
    logits[:, A + 1] = rng.uniform(-3.0, 3.0, 64)  # std ~0.02 to ~1.3
    x = rng.normal(0.0, 2.0, (64, A)).astype(np.float32)
    x[:, [0, 3, 4, 5, 6]] = np.clip(x[:, [0, 3, 4, 5, 6]], -3, 3)

    dist = wrapped.create_dist(jp.asarray(logits))
    loc, scale = np.asarray(dist.loc, np.float64), np.asarray(dist.scale, np.float64)
    k = 2.0 * np.arange(-20, 21)
    d = (x[..., None] - loc[..., None] + k) / scale[..., None]
    e = -0.5 * d**2
    top = e.max(-1)
    circle = top + np.log(np.exp(e - top[..., None]).sum(-1)) - np.log(scale)
    circle -= 0.5 * np.log(2 * np.pi)
    periodic = np.zeros(A, bool)
    periodic[[1, 2]] = True
    gauss = -0.5 * ((x - loc) / scale) ** 2 - np.log(scale) - 0.5 * np.log(2 * np.pi)
    tanh_ldj = 2.0 * (np.log(2.0) - x - np.log1p(np.exp(-2.0 * x)))
    want = np.where(periodic, circle, gauss - tanh_ldj).sum(-1)
    got = np.asarray(wrapped.log_prob(jp.asarray(logits), jp.asarray(x)))
    np.testing.assert_allclose(got, want, rtol=2e-4, atol=2e-4)
    # Without the option: the Gaussian of the raw sample on every entry, as before.
    np.testing.assert_allclose(
        np.asarray(plain.log_prob(jp.asarray(logits), jp.asarray(x))),
        (gauss - np.where(periodic, 0.0, tanh_ldj)).sum(-1),
        rtol=2e-4,
        atol=2e-4,
    )
    # A whole period on the mean (the raw logit) or on the sample changes nothing.
    shift = np.zeros(2 * A, np.float32)
    shift[[1, 2]] = [2.0, -4.0]
    x_shift = x + np.where(periodic, 6.0, 0.0).astype(np.float32)
    for lg, xs in ((logits + shift, x), (logits, x_shift)):
        np.testing.assert_allclose(
            np.asarray(wrapped.log_prob(jp.asarray(lg), jp.asarray(xs))), got, rtol=1e-4, atol=1e-4
        )
    # A density on the circle: over [-1, 1) it integrates to 1, for a narrow and a wide std.
    grid = np.linspace(-1.0, 1.0, 4001)[:-1]
    for std in (0.05, 0.3, 1.5):
        dens = np.exp(
            np.asarray(
                ppo.wrapped_normal_log_prob(
                    jp.asarray(grid, jp.float32),
                    jp.float32(7.3),
                    jp.full(grid.shape, std, jp.float32),
                )
            )
        )
        assert dens.sum() * (grid[1] - grid[0]) == pytest.approx(1.0, rel=1e-4)
    with pytest.raises(ValueError, match="wrapped_likelihood"):
        ppo.make_networks(ppo.PPOConfig(wrapped_likelihood=True), layout.OBS_SIZE, A)


@pytest.mark.slow
def test_track_and_gait_returns_on_a_tiny_run(sac_tiny):
    """eval.track --all-steps --zero-action on the tiny cpu-preset run with the gait prior
    option (sac_tiny): one row per kept checkpoint with its logged wall time, and the
    prior's zero action (a tripod at the commanded speed) walks within 15 % where the
    tiny policy need not. Then eval.gait_returns on the same run."""
    from eval import track
    from vkhex.learn import checkpoint as ckpt

    run = sac_tiny
    checkpointer = ckpt.Checkpointer(run)
    kept = checkpointer.steps()
    checkpointer.close()
    out = track.track(str(run), [0.3], 4.0, False, [0], 0.15, all_steps=True, zero_action=True)
    assert [c["step"] for c in out["checkpoints"]] == kept and len(kept) >= 2
    for c in out["checkpoints"]:
        assert c["wall_seconds"] is not None and c["wall_seconds"] > 0
        assert [r["cmd"] for r in c["rows"]] == [0.3]
    zero = out["zero_action"]["rows"][0]
    assert out["zero_action"]["walks"], zero
    assert abs(zero["mean_speed"] - 0.3) <= 0.15 * 0.3 and not zero["fell"]
    # eval.gait_returns on the same run: every candidate at one speed, the returns
    # are their terms' sums, the summary picks the best fixed gait, and the zero
    # action's return equals a plain loop of the env's jitted step from the same key.
    import jax
    import jax.numpy as jp

    from eval import gait_returns
    from vkhex.sim import rewards, rollout
    from vkhex.sim.env import VkHexEnv

    res = gait_returns.main(["--run", str(run), "--speeds", "0.3", "--seeds", "1", "--nominal"])
    assert set(res["results"]) == {*gait_returns.FIXED, "policy"}
    cfg = rollout.eval_config(base=ml_collections.ConfigDict(experiment.read_config(run)["env"]))
    env = VkHexEnv(cfg)
    assert res["episode_steps"] == env.episode_steps
    for name, (row,) in res["results"].items():
        terms = [v for k, v in row.items() if k.startswith("return/") and not k.endswith("_sd")]
        assert len(terms) == len(rewards.TERMS), name
        assert row["return"] == pytest.approx(sum(terms), rel=1e-5), name
    (summ,) = res["summary"]
    fixed = {k: v for k, v in summ["return"].items() if k in gait_returns.FIXED}
    assert summ["best_fixed"] == max(fixed, key=fixed.get)
    assert summ["policy_minus_zero"] == pytest.approx(summ["return"]["policy"] - fixed["zero"])

    step = jax.jit(env.step)
    # Reset jitted (an eager reset compiles op by op, and its state would make the step
    # compile twice).
    start = jax.jit(lambda key: env.set_command(env.reset(key), jp.array([0.3, 0.0, 0.0])))
    state = start(jax.random.fold_in(jax.random.PRNGKey(0), 0))
    total = 0.0
    for _ in range(env.episode_steps):
        state = step(state, jp.zeros(env.action_size))
        total += float(state.reward)
        if float(state.done):
            break
    assert res["results"]["zero"][0]["return"] == pytest.approx(total, rel=1e-4)


def test_ppo_eval_at_start_false_skips_only_the_step0_evaluation(monkeypatch):
    """``eval_at_start=False``: Brax's first run_evaluation call (step 0, before training)
    returns no metrics and never reaches the evaluator; every later call does, as does the
    first with the default ``True``."""
    from brax.training import acting

    from vkhex.learn import ppo

    seen = []

    def fake(self, policy_params, training_metrics, **kwargs):
        seen.append(policy_params)
        return {"eval/episode_reward": float(len(seen))}

    monkeypatch.setattr(acting.Evaluator, "_eval_state_to_donate", None, raising=False)
    monkeypatch.setattr(acting.Evaluator, "run_evaluation", fake)
    ev = acting.Evaluator.__new__(acting.Evaluator)
    with ppo._one_evaluation_compile(eval_at_start=False):
        assert ev.run_evaluation({"w": 1.0}, {}) == {}
        assert seen == []
        assert ev.run_evaluation({"w": 2.0}, {}) == {"eval/episode_reward": 1.0}
    assert acting.Evaluator.run_evaluation is fake
    with ppo._one_evaluation_compile():
        assert ev.run_evaluation({"w": 3.0}, {}) == {"eval/episode_reward": 2.0}
    assert len(seen) == 2
