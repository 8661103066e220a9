"""The PPO backend of ``vkhex.learn.experiment.run``: Brax's PPO trainer.

Brax's trainer and loss are used as they are, with optional additions to Brax's PPO
loss (off in the "paper" preset; the `fast` / `cpu` presets turn the smoothness term on):

- ``actor_prior_weight`` > 0 adds w * mean(a_mode^2) (``prior_loss``), a pull of the
  policy's mode action toward the gait prior's zero action: the same setting as the
  off-policy trainers', in the units of PPO's loss;
- ``std_ceiling`` adds a penalty on the policy's pre-tanh std above that ceiling
  (``std_ceiling_loss``), a bound on how widely PPO explores (why: the field's comment);
- ``smoothness_weight`` > 0 adds a penalty on the change of the policy's mode action
  from one decision to the next (``smoothness_loss``, a temporal smoothness term on the
  mean, as in Mysore et al. 2021's CAPS; why: the field's comment).

and one to its action distribution: ``wrapped_likelihood`` takes the periodic entries'
log-prob as the wrapped normal's (``PeriodicTanhDistribution``).

Brax's ``ppo.train`` has no hook for the loss, so ``_loss_with_terms`` swaps
``brax...ppo.losses.compute_ppo_loss`` for the wrapped one while ``train`` runs (it reads
that attribute when it starts).

Hyperparameters are named presets (data, not code). Networks follow the
paper's sizes: policy [256, 256] tanh (Fig. 4, Table 2), value [400, 300].

Resume: Brax's ``ppo.train`` takes ``restore_params`` (observation normalizer,
policy and value parameters) but has no way to hand it the Adam moments or its
step counter, so a PPO resume restarts the optimizer moments from zero and
counts steps from the checkpoint's step. The off-policy trainers resume exactly.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import math
from collections.abc import Mapping
from typing import Any

import jax
import jax.numpy as jp
import numpy as np
from brax.training import acting, distribution
from brax.training.acme import running_statistics
from brax.training.agents.ppo import losses as ppo_losses
from brax.training.agents.ppo import networks as ppo_networks
from brax.training.agents.ppo import train as brax_ppo
from flax import linen

from vkhex.learn import experiment, validate
from vkhex.learn.agents.config import EXPLORATION_STD, PERIODIC_OFFSETS
from vkhex.learn.agents.networks import (
    periodic_mask,
    squash,
    wrap_unit,
    wrapped_normal_log_prob,
)
from vkhex.learn.agents.offpolicy import check_periodic
from vkhex.learn.agents.wrappers import decision_discount
from vkhex.robot import observation
from vkhex.sim import env as vkenv


def _device_put_replicated(x: Any, devices: Any) -> Any:
    """jax.device_put_replicated, removed in jax 0.10: a leading device axis, sharded.

    Each array is put strongly typed on a mesh whose axis has the name of Brax PPO's pmap
    axis, the form in which its pmapped training epoch returns the training state (a pmap
    output's NamedSharding names its mesh axis after the pmap's ``axis_name``). Put in any
    other form (the old shim's axis "devices"), the first epoch's state differs from
    every later one's and the epoch is lowered and compiled a second time at its second
    call (measured on the 2-core CPU: 3.2 s; one H200: 11.5-13.6 s, the XLA half a cache
    load)."""
    mesh = jax.sharding.Mesh(np.array(devices), (brax_ppo._PMAP_AXIS_NAME,))
    sharding = jax.sharding.NamedSharding(
        mesh, jax.sharding.PartitionSpec(brax_ppo._PMAP_AXIS_NAME)
    )

    def put(a: Any) -> jax.Array:
        a = jp.asarray(a)
        a = jp.asarray(a, dtype=a.dtype)  # strong type, as a pmap output has
        return jax.device_put(jp.broadcast_to(a, (len(devices), *a.shape)), sharding)

    return jax.tree.map(put, x)


# Brax 0.14.2's PPO still calls jax.device_put_replicated, which jax 0.10 (the
# pinned version, and 0.11 on the GPU image) removed; supply the equivalent.
if not hasattr(jax, "device_put_replicated"):
    jax.device_put_replicated = _device_put_replicated


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """Arguments of ``brax.training.agents.ppo.train.train`` that vkhex sets."""

    num_envs: int = 2048
    num_timesteps: int = 50_000_000
    episode_length: int = 1000  # env steps (decisions); trainers set env.episode_steps
    learning_rate: float = 3e-4  # Table 2 (given for SAC; kept for all four)
    discounting: float = 0.99  # Table 2, per 100 Hz tick (wrappers.decision_discount)
    entropy_cost: float = 1e-3
    unroll_length: int = 20
    batch_size: int = 512
    num_minibatches: int = 32
    num_updates_per_batch: int = 4
    gae_lambda: float = 0.95
    clipping_epsilon: float = 0.2
    reward_scaling: float = 1.0
    max_grad_norm: float = 1.0
    # Brax's learning-rate schedule: None (a fixed learning_rate) or "ADAPTIVE_KL" (the
    # rate divided by 1.5 when an update's KL exceeds 2 desired_kl, multiplied by 1.5 below
    # half of it, as rsl_rl's PPO for legged robots does; Brax then also updates the
    # observation normalizer after the epoch's updates, not before). Why it is offered:
    # the fast preset's first update logged kl_mean 1.9e4 and its second 1.9 (one H200,
    # eleventh session), 100-1000x the usual 0.01 trust region (the first partly the
    # normalizer's jump). None by default: measured only on the CPU (cpu preset, seed 0,
    # 20k decisions, twelfth session) it held kl_mean at 0.016 and the policy hardly moved
    # (0.25-0.31 m/s at every command; eval/results/track_ppo_cpu_default_seed0_adaptive_kl.json).
    learning_rate_schedule: str | None = None
    desired_kl: float = 0.01
    normalize_observations: bool = True
    policy_hidden_sizes: tuple[int, ...] = (256, 256)
    value_hidden_sizes: tuple[int, ...] = (400, 300)
    num_evals: int = 20
    num_eval_envs: int = 128
    # Brax's default evaluates the stochastic policy (deterministic_eval=False); vkhex
    # evaluates the deterministic one, as the off-policy trainers and load_policy do,
    # so eval/episode_reward is comparable across the four algorithms (Fig. 8).
    deterministic_eval: bool = True
    # Brax evaluates the untrained policy before the first training epoch (its step-0
    # point): an evaluation-unroll compile and a full evaluation episode before training
    # starts (measured on an H100, warm cache, fast preset: about 16 of the 43 s to the
    # first training step). False skips that one evaluation, so training starts at once;
    # the unroll then compiles at the first evaluation after training (the same compile,
    # later), and the learning curve starts at the first epoch instead of step 0.
    eval_at_start: bool = True
    # Brax's evaluator (run_evals): after each epoch a separate unroll of num_eval_envs
    # envs for one episode, whose eval/* metrics make the progress line's return and the
    # learning curves. False skips it: checkpoints and progress still come num_evals times
    # a run, with the training batch's own figures (``rollout_metrics``: reward per
    # decision, fall rate). Why it is offered: that unroll is a second program as large as
    # the training epoch; measured on one H200 (fast preset, 4096 envs, cold cache,
    # twenty-fourth session) its first call took 52-67 s (XLA 45-53 s) and each later one
    # 5 s, against 20 s per training epoch, so a 262 s run trained 2-3 epochs. Training is
    # the same without it: the evaluator draws from a key of its own (measured, cpu preset,
    # 2 epochs: the checkpointed policies of runs with and without it are bit-identical).
    # Off in `fast` (time to a gait), on in `cpu` (its compile is 30 s of a 15-minute run)
    # and `paper` (Fig. 8's evaluation curves; a run without evaluations has none,
    # ``eval.reproduce`` lists it as such).
    run_evals: bool = True
    seed: int = 0
    # w of ``prior_loss``: 0 = Brax's loss exactly (the paper has no such term). In
    # units of Brax's clipped surrogate on normalised advantages (O(1)). Why it
    # exists: under the cpu preset's gait prior, PPO without it walked at its first
    # checkpoint (41k steps) and then drifted (0.048 m/s at a 0.1 command by 369k
    # steps, falls at 0.5-0.6 m/s on randomised models, episode return 330-570 below
    # the zero action's at every speed: eval.gait_returns).
    actor_prior_weight: float = 0.0
    # Pre-tanh exploration std at init. None: Brax's tanh-normal, softplus(~0) + 0.001 =
    # 0.69. A number s scales Brax's std by s / 0.694 (its var_scale), so the policy
    # starts at s and learns it as before. The cpu/fast presets start at
    # agents.config.EXPLORATION_STD (why: there).
    init_std: float | None = None
    # Action entries the policy produces as angles, wrapped onto [-1, 1) instead of
    # tanh-squashed (``PeriodicTanhDistribution``; why: vkhex.learn.agents.networks). () =
    # Brax's tanh-normal on all (every run before this key); cpu/fast: the phase offsets.
    periodic_entries: tuple[int, ...] = ()
    # Not in the paper: a ceiling on the policy's pre-tanh std (``std_ceiling_loss``), None
    # = Brax's loss. Why it exists: PPO never narrowed its exploration of the gait
    # pattern. From 0.3 at init the fast preset's lags' std rose to 0.45-1.09 and stayed
    # there in every run (SAC's entropy target takes its std from 0.3 to 0.10-0.14 by ~300k
    # decisions), and with the policy's own noise at a std of 0.7 the reward ranks slow
    # gaits first (stepping in place at 0.1 m/s; eval.gait_landscape --action_noise, and
    # eval.policy_shift; twentieth session). Below the ceiling PPO moves its std freely.
    # Measured and off: at 0.3 (fast preset, seeds 0-4, one H100, 319,488 decisions each)
    # the std held at 0.20-0.26, but no checkpoint of any seed walks (0.13-0.31 m/s at
    # every command 0.1-0.6; eval return 73-75 against the default's 77-95), and the lags'
    # unbounded pre-wrap means ran away instead: 5-36 per ~100k decisions against the
    # default's 0.3-1.0 (the wrapped lags between checkpoints then differ by 0.32-0.63, as
    # unrelated draws do, 0.5), and the duty sat at 0.27-0.44 whatever the command
    # (eval/results/{track,policy_shift}_ppo_h100_4096_stdceil03_seed*.json).
    std_ceiling: float | None = None
    # w of ``std_ceiling_loss``, per squared log-ratio summed over the 7 entries, in units of
    # Brax's surrogate on normalised advantages (O(1)): large, so the ceiling acts nearly
    # as a bound (measured at a ceiling of 0.3: the logged penalty 0-0.006, the batch's
    # mean std 0.20-0.26).
    std_ceiling_weight: float = 10.0
    # Not in the paper, measured and off: the periodic entries'
    # likelihood as the wrapped normal's (``wrapped_normal_log_prob``) instead of the
    # unwrapped Gaussian's. Why it exists: the environment sees only the wrapped lag, but
    # PPO's ratio, clip and logged KL are computed on the Gaussian of the raw sample, so
    # a mean a whole period away reads as a different policy, and a std wider than the
    # circle still reads as ever more spread; the twenty-first session's runs moved the
    # lags' pre-wrap means by 5-36 per ~100k decisions (docs/learning.md). With it the
    # likelihood, and so the ratio and the clip, is the same for means a period apart,
    # and its gradient in the std vanishes as the wrapped distribution nears uniform.
    # Measured (fast preset, seeds 0-3, one H200, 745,472 decisions each): newest
    # checkpoints walk in 3 of 4 (the default: 2 of 3), checkpoints in 12 of 28 (8 of 15),
    # the misses slow at 0.1-0.35 m/s as before; the lags' std drifted wider (0.51-1.24,
    # the default's 0.41-0.84) and the wrapped lags still change between checkpoints as
    # unrelated draws do (0.37-0.58; eval/results/*_ppo_h200_4096_wrapped_seed*.json).
    wrapped_likelihood: bool = False
    # Not in the paper, off in "paper", 1 in `fast` / `cpu` (SMOOTHNESS_WEIGHT): w of
    # ``smoothness_loss``, w * mean over transitions of sum_j d_j^2, d the change of the
    # mode action between a decision's observation and the next one's, in units of
    # Brax's surrogate on normalised advantages (O(1)). Why it exists (twenty-second
    # session, docs/learning.md): PPO's deterministic policy changes its gait from one
    # decision to the next, and the change is what costs it the low speeds. Over 12
    # randomized models after 2 start-up decisions, PPO (wrapped likelihood, H200 seed 0,
    # newest) moves its mode lags by 0.39-0.56 per decision at 0.1 / 0.3 / 0.6 m/s (a
    # circle of length 2: unrelated draws differ by 0.5), SAC (seed 0, H200) by 0.02-0.06
    # at 0.1-0.3; PPO's along-command speed then varies 0.028 m/s (S.D.) between
    # decisions at a 0.1 command against SAC's 0.006, so its velocity term is flat
    # (-1.06 to -1.09 per decision for step changes that walk 0.086-0.103 m/s, against
    # SAC's -0.30 with a peak at the command), and at 0.1 m/s it walks 0.072-0.091. The reward's
    # own action-rate term cannot fix this in PPO: it is paid on the sampled actions,
    # whose lag noise (pre-wrap std 0.5-1.2) dwarfs the mean's change, so only a term on
    # the mean reaches it. d is the short way round the circle on periodic entries.
    # First check in training (cpu preset, 4,096 decisions, seed 0, one run each; neither
    # walks yet; docs/results/cpu_s22_smoothness/): w = 1 against 0, the mode lags'
    # change per decision 0.03-0.06 against 0.34-0.60, the decisions' speed S.D.
    # 0.007-0.012 m/s against 0.052-0.074, eval return 84.1 against 76.1.
    # On the GPU (twenty-third session, fast preset, 4096 envs, seeds 0-2, one H100,
    # 425,984-532,480 decisions each, docs/results/gpu_s23_h100/) w = 1 with the penalty
    # on every pair: **0 of 3 walk at any checkpoint** (the default: 3 of 3 have a walking
    # checkpoint): the gait held (the mode's change per decision 0.01-0.03 at every
    # command) but the speeds stayed within 0.10-0.45 m/s over commands 0.1-0.6 at every
    # checkpoint, the newest' duty 0.26-0.36 at any command: it stopped following it. The
    # pairs that span a command change (one per 10 s episode, the command redrawn at 5 s)
    # are where the task asks the action to change most: SAC's mode action changes by
    # 3.25 (squared, summed) across a redraw against 0.12 under a held command, PPO with
    # the term by 0.119 (docs/results/cpu_s23_smoothness_held/), so the penalty paid the
    # policy to ignore the command. Now pairs whose next observation carries another
    # command than their own are left out (``held_command``): on the CPU A/B above the
    # held-pair change stays 0.044 (0.037 unmasked) and the answer to a redraw is 1.37
    # (0.37); at the cpu preset's full budget 0.022 / 1.17 (0.017 / 0.23), speeds
    # 0.15-0.39 m/s over 0.1-0.6 (0.18-0.35), still not walking. On the GPU with the
    # mask (twenty-fourth session, fast preset, seeds 0-2, one H200, 212,992-319,488
    # decisions in the 262 s each had; docs/results/gpu_s24_h200/): newest checkpoints walk
    # in 2 of 3 (as the default's 2 of 3), checkpoints in 4 of 8; every newest adapts its
    # duty 0.15-0.16 -> 0.52-0.55 (the default: 2 of 3), the mode's change per decision
    # 0.00-0.05 (0.42-0.58) and the decisions' speed S.D. <= 0.032 m/s at every command;
    # held-pair change 0.009-0.022, redraw 2.3-9.7 (SAC's 0.12 / 3.25). So the `fast` and
    # `cpu` presets turn it on (w = 1); "paper" keeps it off.
    smoothness_weight: float = 0.0


# Not in the paper: the `fast` / `cpu` presets' w of ``smoothness_loss`` (the mode
# action's change under a held command; why and what it measured: the field's comment).
SMOOTHNESS_WEIGHT = 1.0

# Brax's tanh-normal std of a zero network output: softplus(0) + min_std 0.001.
BRAX_INIT_STD = math.log(2.0) + 0.001

PRESETS: dict[str, PPOConfig] = {
    # PPO has no Table 2 of its own in the paper; "paper" keeps Table 2's shared
    # settings (lr, discount, network sizes) with standard Brax-scale batching.
    "paper": PPOConfig(),
    # Thousands of GPU envs, from scratch (no pull: actor_prior_weight 0). One env step
    # is a decision of a gait cycle (350 physics steps), so samples are dear.
    "fast": PPOConfig(
        num_envs=4096,
        num_timesteps=4_000_000,
        # Decisions per env per update (Brax's default 20; vkhex had 8): 2, an update
        # every 8,192 decisions (2.9M physics steps). Why: with 8 the eleventh session's
        # H200 run made 12 updates in 280 s (393,216 decisions) and did not walk (0.148
        # m/s at 0.1); with 2 (one H200, twelfth session, seed 0, alone, cold cache) its
        # first checkpoint, 13 updates / 106,496 decisions / 195 s after the start, walks
        # 0.1-0.6 m/s within 15 %, nominal and on randomized models
        # (eval/results/track_ppo_h200_4096_unroll2*.json). The per-decision discount
        # (0.99^70 = 0.49) makes GAE's horizon about two decisions anyway.
        unroll_length=2,
        batch_size=256,
        num_minibatches=16,
        # More reuse of each batch than Brax's 4 epochs at 3e-4 (Table 2's lr): samples are
        # dear and updates cheap (a decision then was half a cycle). Measured on one
        # H100 (2026-12-23, seed 0, 786,432 decisions in 267 s, neither walking yet): with
        # 4 / 3e-4 the policy walked 0.14-0.36 m/s whatever the command (0.1-0.6); with
        # 16 / 1e-3 it tracked 0.4-0.6 m/s within 3 % and its duty rose with speed
        # (0.165 at 0.1 m/s, 0.52 at 0.6), 0.054 / 0.129 m/s at 0.1 / 0.2 m/s
        # (eval/results/track_ppo_h100_4096_spaced{,_upb16_lr1e3}.json).
        num_updates_per_batch=16,
        learning_rate=1e-3,
        num_evals=11,
        num_eval_envs=256,
        init_std=EXPLORATION_STD,
        periodic_entries=PERIODIC_OFFSETS,
        eval_at_start=False,
        run_evals=False,
        smoothness_weight=SMOOTHNESS_WEIGHT,
    ),
    # The 2-core CPU default: few envs, short unrolls, about 15 minutes (20k decisions
    # of a gait cycle: the physics of the 40k half-cycle decisions it trained before).
    "cpu": PPOConfig(
        num_envs=32,
        num_timesteps=20_000,
        unroll_length=8,
        batch_size=32,
        num_minibatches=8,
        num_updates_per_batch=4,
        num_evals=6,
        num_eval_envs=8,
        init_std=EXPLORATION_STD,
        periodic_entries=PERIODIC_OFFSETS,
        eval_at_start=False,
        smoothness_weight=SMOOTHNESS_WEIGHT,
    ),
}


class PeriodicTanhBijector:
    """Brax postprocessor: tanh, and ``agents.networks.wrap_unit`` (Jacobian 1) on the
    ``periodic`` entries."""

    def __init__(self, periodic: tuple[int, ...]):
        self._periodic = tuple(periodic)

    def _mask(self, x):
        return periodic_mask(x.shape[-1], self._periodic)

    def forward(self, x):
        return squash(x, self._periodic)

    def inverse(self, y):
        return jp.where(self._mask(y), y, jp.arctanh(y))

    def forward_log_det_jacobian(self, x):
        tanh_ldj = distribution.TanhBijector().forward_log_det_jacobian(x)
        return jp.where(self._mask(x), 0.0, tanh_ldj)


class PeriodicTanhDistribution(distribution.NormalTanhDistribution):
    """Brax's tanh-normal with ``PeriodicTanhBijector``. log_prob on a periodic entry is
    the Gaussian's of the raw sample (see ``agents.networks.tanh_gaussian_log_prob``), or
    with ``wrapped`` the wrapped normal's (``wrapped_normal_log_prob``); its entropy is
    the Gaussian's capped at log 2, the entropy of the uniform distribution on the circle
    [-1, 1), which a wrapped Gaussian approaches (so an entropy bonus cannot grow the
    std without bound)."""

    def __init__(
        self,
        event_size: int,
        periodic: tuple[int, ...],
        var_scale: float = 1.0,
        wrapped: bool = False,
    ):
        super().__init__(event_size=event_size, var_scale=var_scale)
        self._postprocessor = PeriodicTanhBijector(periodic)
        self._wrapped = wrapped

    def log_prob(self, parameters, actions):
        if not self._wrapped:
            return super().log_prob(parameters, actions)
        dist = self.create_dist(parameters)
        tanh = dist.log_prob(actions) - self._postprocessor.forward_log_det_jacobian(actions)
        circle = wrapped_normal_log_prob(actions, dist.loc, dist.scale)
        return jp.sum(jp.where(self._postprocessor._mask(actions), circle, tanh), axis=-1)

    def entropy(self, parameters, seed):
        dist = self.create_dist(parameters)
        per_entry = dist.entropy() + self._postprocessor.forward_log_det_jacobian(
            dist.sample(seed=seed)
        )
        mask = self._postprocessor._mask(per_entry)
        per_entry = jp.where(mask, jp.minimum(per_entry, math.log(2.0)), per_entry)
        return jp.sum(per_entry, axis=-1)


def with_terms(base_loss, *terms):
    """Brax's PPO loss (``base_loss``, same signature) plus extra terms, each
    ``term(logits, policy, data, dist) -> (penalty, metrics)``: logits the policy's output
    at the batch's observations (the network applied once for all terms), ``policy(obs)``
    the network at other observations, ``dist`` the action distribution. The penalties
    add to the loss, their metrics to Brax's (logged as ``training/<name>``)."""

    def loss(params, normalizer_params, data, rng, ppo_network, **kwargs):
        total, metrics = base_loss(params, normalizer_params, data, rng, ppo_network, **kwargs)
        policy = functools.partial(
            ppo_network.policy_network.apply, normalizer_params, params.policy
        )
        logits = policy(data.observation)
        for term in terms:
            penalty, extra = term(logits, policy, data, ppo_network.parametric_action_distribution)
            total, metrics = total + penalty, {**metrics, **extra}
        return total, metrics

    return loss


def rollout_metrics(data) -> dict[str, jax.Array]:
    """What the training batch says of the stochastic policy (logged as ``training/<name>``
    with Brax's loss metrics, no penalty): ``rollout_reward``, the mean reward per
    decision (before ``reward_scaling``); ``rollout_fall``, the fraction of transitions
    that end in a termination (discount 0 and not a time-limit truncation)."""
    truncation = data.extras["state_extras"]["truncation"]
    fall = (1.0 - data.discount) * (1.0 - truncation)
    return {"rollout_reward": jp.mean(data.reward), "rollout_fall": jp.mean(fall)}


def _rollout_term(logits, policy, data, dist):
    return jp.zeros(()), rollout_metrics(data)


def _prior_term(weight: float):
    def term(logits, policy, data, dist):
        penalty = weight * jp.mean(jp.square(dist.mode(logits)))
        return penalty, {"prior_loss": penalty}

    return term


def _std_ceiling_term(ceiling: float, weight: float):
    def term(logits, policy, data, dist):
        std = dist.create_dist(logits).scale
        excess = jp.maximum(jp.log(std / ceiling), 0.0)
        penalty = weight * jp.mean(jp.sum(jp.square(excess), axis=-1))
        return penalty, {"std_ceiling_loss": penalty, "policy_std": jp.mean(std)}

    return term


def held_command(obs: Any, next_obs: Any) -> jax.Array:
    """1.0 where a transition's next observation carries the same command as its
    observation, else 0.0: [...] of the batch's leading axes. A dict observation (env
    ``privileged_critic``) is read at its policy's "state"."""
    if isinstance(obs, Mapping):
        obs, next_obs = obs["state"], next_obs["state"]
    same = observation.part(obs, "target_vel") == observation.part(next_obs, "target_vel")
    return jp.all(same, axis=-1).astype(jp.float32)


def _smoothness_term(weight: float, periodic: tuple[int, ...]):
    def term(logits, policy, data, dist):
        d = dist.mode(policy(data.next_observation)) - dist.mode(logits)
        if periodic:
            d = jp.where(periodic_mask(d.shape[-1], periodic), wrap_unit(d), d)
        change = jp.sum(jp.square(d), axis=-1)
        keep = data.discount * (1.0 - data.extras["state_extras"]["truncation"])
        keep = keep * held_command(data.observation, data.next_observation)
        mean_change = jp.sum(keep * change) / jp.maximum(jp.sum(keep), 1.0)
        penalty = weight * mean_change
        return penalty, {"smoothness_loss": penalty, "mode_change": mean_change}

    return term


def prior_loss(base_loss, weight: float):
    """Brax's PPO loss plus ``weight * mean(a_mode^2)``, a_mode = the policy's mode
    action (tanh of the mean for Brax's tanh-normal), over the batch and the 7 action
    entries; logged as ``training/prior_loss``. Same signature as ``base_loss``."""
    return with_terms(base_loss, _prior_term(weight))


def std_ceiling_loss(base_loss, ceiling: float, weight: float):
    """Brax's PPO loss plus ``weight * mean(sum_i relu(log(std_i / ceiling))^2)``, std the
    policy's pre-tanh std at the batch's observations, summed over the action entries and
    averaged over the batch; logged as ``training/std_ceiling_loss``, with the batch's mean
    std as ``training/policy_std``. Same signature as ``base_loss``."""
    return with_terms(base_loss, _std_ceiling_term(ceiling, weight))


def smoothness_loss(base_loss, weight: float, periodic: tuple[int, ...]):
    """Brax's PPO loss plus ``weight * sum_t m_t sum_j d_tj^2 / max(sum_t m_t, 1)``: d_t
    the change of the policy's mode action from transition t's observation to its next
    observation, the short way round (``wrap_unit``) on the ``periodic`` entries; m_t =
    discount * (1 - truncation) * held_command, so no pair spans an episode's end (the next
    observation there is the reset's) or a change of command (where the task asks the
    action to change: with those pairs in, PPO learned to ignore the command). Logged as
    ``training/smoothness_loss``, with the batch's mean sum_j d_j^2 over the kept pairs as
    ``training/mode_change``. Same signature as ``base_loss``."""
    return with_terms(base_loss, _smoothness_term(weight, periodic))


@contextlib.contextmanager
def _loss_with_terms(cfg: PPOConfig):
    """Brax's ``compute_ppo_loss`` plus the terms of ``prior_loss`` (``actor_prior_weight``
    > 0), ``smoothness_loss`` (``smoothness_weight`` > 0) and ``std_ceiling_loss`` (a
    ``std_ceiling``), in one ``with_terms`` wrapper that also logs ``rollout_metrics``,
    inside the block; Brax's own after it."""
    base = ppo_losses.compute_ppo_loss
    terms = [_rollout_term]
    if cfg.actor_prior_weight > 0:
        terms.append(_prior_term(cfg.actor_prior_weight))
    if cfg.smoothness_weight < 0:
        raise ValueError(f"smoothness_weight must be >= 0, got {cfg.smoothness_weight}")
    if cfg.smoothness_weight > 0:
        terms.append(_smoothness_term(cfg.smoothness_weight, tuple(cfg.periodic_entries)))
    if cfg.std_ceiling is not None:
        if cfg.std_ceiling <= 0:
            raise ValueError(f"std_ceiling must be positive, got {cfg.std_ceiling}")
        terms.append(_std_ceiling_term(cfg.std_ceiling, cfg.std_ceiling_weight))
    wrapped = with_terms(base, *terms)
    ppo_losses.compute_ppo_loss = wrapped
    try:
        yield
    finally:
        ppo_losses.compute_ppo_loss = base


def _canonical(tree: Any) -> Any:
    """Every array of ``tree`` strongly typed on a SingleDeviceSharding of its device."""

    def one(x: Any) -> Any:
        if not isinstance(x, jax.Array):
            return x
        (device,) = x.devices()
        return jax.device_put(
            jp.asarray(x, dtype=x.dtype), jax.sharding.SingleDeviceSharding(device)
        )

    return jax.tree.map(one, tree)


@contextlib.contextmanager
def _one_evaluation_compile(eval_at_start: bool = True):
    """Brax's ``Evaluator.run_evaluation`` with its inputs in one form at every call.

    Brax 0.14.2 compiled its evaluation unroll (the largest program of a PPO start) again
    at the second evaluation, a different XLA program (measured on the 2-core CPU: 50.8 s,
    then 63.9 s, two cache entries): the step-0 call gets the state of a jitted reset
    (SingleDeviceSharding) and a weak-typed ``std_eps`` in the normalizer, later calls the
    previous unroll's output state (a NamedSharding) and a strong ``std_eps``. Inside the
    block every call's policy params and donated state are put in the same form first
    (``_canonical``), so the unroll compiles once. Values are unchanged.
    ``eval_at_start=False``: the first call (Brax's step-0 evaluation, before any
    training) returns no metrics without compiling or running the unroll."""
    original = acting.Evaluator.run_evaluation
    calls = [0]

    def run_evaluation(self, policy_params, *args, **kwargs):
        calls[0] += 1
        if calls[0] == 1 and not eval_at_start:
            return {}
        self._eval_state_to_donate = _canonical(self._eval_state_to_donate)
        return original(self, _canonical(policy_params), *args, **kwargs)

    acting.Evaluator.run_evaluation = run_evaluation
    try:
        yield
    finally:
        acting.Evaluator.run_evaluation = original


class _NoEvaluator:
    """Brax's ``acting.Evaluator`` for a run without evaluations (``run_evals=False``).

    Brax builds its evaluator whatever ``run_evals`` says, and the constructor compiles and
    runs a jitted reset of the evaluation envs (measured: 14 s on the 2-core CPU, 18-23 s
    on one H200, cold cache) that such a run never uses. This one builds nothing; Brax
    calls no method of it when ``run_evals`` is False, and any call fails loudly."""

    def __init__(self, *args: Any, **kwargs: Any):
        pass

    def run_evaluation(self, *args: Any, **kwargs: Any):
        raise AssertionError("run_evals=False: Brax asked for an evaluation")


@contextlib.contextmanager
def _evaluator(run_evals: bool):
    """Inside the block Brax's PPO builds ``_NoEvaluator`` when ``run_evals`` is False,
    its own ``acting.Evaluator`` otherwise."""
    original = acting.Evaluator
    if not run_evals:
        acting.Evaluator = _NoEvaluator
    try:
        yield
    finally:
        acting.Evaluator = original


def preset_names() -> tuple[str, ...]:
    return tuple(PRESETS)


# config.json keys a resume may not change (see vkhex.learn.rundir.resume_changes): the
# algorithm and the shapes of the saved (normalizer, policy, value) params.
FIXED_ON_RESUME = (
    "algorithm",
    "agent.policy_hidden_sizes",
    "agent.value_hidden_sizes",
    "agent.seed",
    "env.privileged_critic",
)
_FLAGS = {"num_envs": "--num_envs", "num_timesteps": "--num_timesteps"}


def make_record(
    args: experiment.RunArgs, preset: str, env_config: Any, resume: dict | None
) -> tuple[dict[str, Any], PPOConfig]:
    """(what config.json holds, the PPO config), checked against Brax's requirements
    (UsageError otherwise); nothing is built or written."""
    overrides = validate.agent_overrides(PPOConfig, args.agent_overrides)
    if resume is not None:
        cfg = _config_from_json(resume["agent"])
    else:
        cfg = PRESETS[preset]
        overrides = {"episode_length": vkenv.episode_steps(env_config), "seed": 0, **overrides}
    for name in (*_FLAGS, "seed"):
        value = getattr(args, name)
        if value is not None:
            overrides[name] = value
    if args.eval_every is not None:
        raise validate.UsageError("--eval_every: PPO evaluates --agent.num_evals times a run")
    cfg = dataclasses.replace(cfg, **overrides)
    validate.check_agent_config(cfg, _FLAGS)
    n = jax.device_count()
    if (cfg.batch_size * cfg.num_minibatches) % cfg.num_envs:
        raise validate.UsageError(
            f"batch_size x num_minibatches ({cfg.batch_size} x {cfg.num_minibatches}) must be "
            f"a multiple of num_envs ({cfg.num_envs}) (Brax PPO)"
        )
    if cfg.num_envs % n:
        raise validate.UsageError(f"num_envs {cfg.num_envs} must divide by the {n} devices")
    if cfg.num_evals < 2 or cfg.num_eval_envs < 1:
        raise validate.UsageError(
            "--agent.num_evals must be >= 2 and --agent.num_eval_envs >= 1 (checkpoints and "
            "progress come with evaluations)"
        )
    record = {
        "algorithm": "ppo",
        "preset": preset,
        "agent": dataclasses.asdict(cfg),
        "env": env_config.to_dict(),
    }
    return record, cfg


def _config_from_json(record: dict[str, Any]) -> PPOConfig:
    names = {f.name for f in dataclasses.fields(PPOConfig)}
    return PPOConfig(
        **{k: tuple(v) if isinstance(v, list) else v for k, v in record.items() if k in names}
    )


def make_networks(
    cfg: PPOConfig,
    obs_size,
    action_size: int,
    preprocess_observations_fn=running_statistics.normalize,
):
    """Brax PPO networks. A dict ``obs_size`` (env ``privileged_critic``) gives the
    policy the 17-D "state" and the value function "privileged_state"."""
    keys = {}
    if isinstance(obs_size, Mapping):
        keys = {"policy_obs_key": "state", "value_obs_key": "privileged_state"}
    nets = ppo_networks.make_ppo_networks(
        obs_size,
        action_size,
        preprocess_observations_fn=preprocess_observations_fn,
        policy_hidden_layer_sizes=cfg.policy_hidden_sizes,
        value_hidden_layer_sizes=cfg.value_hidden_sizes,
        activation=linen.tanh,
        **keys,
    )
    if cfg.wrapped_likelihood and not cfg.periodic_entries:
        raise ValueError("wrapped_likelihood needs periodic_entries")
    if cfg.init_std is None and not cfg.periodic_entries:
        return nets
    var_scale = 1.0 if cfg.init_std is None else cfg.init_std / BRAX_INIT_STD
    if any(not 0 <= i < action_size for i in cfg.periodic_entries):
        raise ValueError(f"periodic_entries {cfg.periodic_entries} outside {action_size} actions")
    if cfg.periodic_entries:
        dist = PeriodicTanhDistribution(
            action_size, cfg.periodic_entries, var_scale, cfg.wrapped_likelihood
        )
    else:
        dist = distribution.NormalTanhDistribution(event_size=action_size, var_scale=var_scale)
    return dataclasses.replace(nets, parametric_action_distribution=dist)


def _policy_item(params):
    """(normalizer of the 17-D policy input, policy params): what load_policy reads.

    With a privileged critic Brax keeps one normalizer per observation key; the policy
    network normalizes and reads only "state", so its slice is all a deployed policy
    needs, and the same policy network then runs on a plain [..., 17] array.
    """
    normalizer, policy_params = params[0], params[1]
    if isinstance(normalizer.mean, Mapping):
        normalizer = normalizer.replace(
            mean=normalizer.mean["state"],
            std=normalizer.std["state"],
            summed_variance=normalizer.summed_variance["state"],
        )
    return normalizer, policy_params


def policy_like(record: dict[str, Any], obs_size: int, action_size: int):
    """(networks, a pytree shaped like (normalizer, policy params)) for restoring."""
    cfg = _config_from_json(record["agent"])
    nets = make_networks(cfg, obs_size, action_size)
    normalizer = running_statistics.init_state(jp.zeros((obs_size,)))
    return nets, (normalizer, nets.policy_network.init(jax.random.PRNGKey(0)))


def deterministic_policy(nets, params):
    make_policy = ppo_networks.make_inference_fn(nets)
    policy = make_policy(params, deterministic=True)
    return lambda obs: policy(obs, jax.random.PRNGKey(0))[0]


def train(ctx: experiment.RunContext) -> None:
    cfg = ctx.agent_config
    env = vkenv.VkHexEnv(ctx.env_config)
    check_periodic(cfg.periodic_entries, env)

    restore, start = None, None
    if ctx.resume_dir is not None and ctx.checkpointer.steps():
        nets = make_networks(cfg, env.observation_size, env.action_size)
        normalizer = running_statistics.init_state(
            jax.tree.map(
                lambda shape: jp.zeros(shape if isinstance(shape, tuple) else (shape,)),
                env.observation_size,
                is_leaf=lambda x: isinstance(x, tuple),
            )
        )
        k = jax.random.PRNGKey(0)
        like = (normalizer, nets.policy_network.init(k), nets.value_network.init(k))
        start, restore = ctx.checkpointer.restore("state", like, quarantine=True)
        print(f"resumed from env step {start:,} (optimizer moments restart)", flush=True)
    elif ctx.resume_dir is not None:
        print(f"{ctx.resume_dir} has no checkpoint yet: starting it afresh", flush=True)

    offset = start or 0
    ctx.begin(offset + cfg.num_timesteps, start)

    def progress_fn(step: int, metrics: dict[str, Any]) -> None:
        m = {k: float(v) for k, v in metrics.items() if jp.ndim(v) == 0}
        if "training/sps" in m:
            m["charts/sps"] = m["training/sps"]
        if step == 0 and start is not None:
            # The resumed run's row at this step is already in metrics.jsonl.
            ctx.progress.update(offset, m)
            return
        ctx.report(offset + step, m)
        if step > 0:
            # Brax calls this after the evaluation that follows each save.
            ctx.interrupt.check()

    def policy_params_fn(step: int, make_policy, params) -> None:
        if step == 0:
            return
        ctx.save(offset + step, params, _policy_item(params), must_be_finite=params)

    network_factory = functools.partial(make_networks, cfg)
    with (
        _loss_with_terms(cfg),
        _one_evaluation_compile(cfg.eval_at_start),
        _evaluator(cfg.run_evals),
    ):
        brax_ppo.train(
            environment=env,
            num_timesteps=cfg.num_timesteps,
            num_envs=cfg.num_envs,
            episode_length=cfg.episode_length,
            randomization_fn=env.randomization_fn,
            learning_rate=cfg.learning_rate,
            entropy_cost=cfg.entropy_cost,
            discounting=decision_discount(cfg.discounting, env),
            unroll_length=cfg.unroll_length,
            batch_size=cfg.batch_size,
            num_minibatches=cfg.num_minibatches,
            num_updates_per_batch=cfg.num_updates_per_batch,
            gae_lambda=cfg.gae_lambda,
            clipping_epsilon=cfg.clipping_epsilon,
            reward_scaling=cfg.reward_scaling,
            max_grad_norm=cfg.max_grad_norm,
            learning_rate_schedule=cfg.learning_rate_schedule,
            desired_kl=cfg.desired_kl,
            normalize_observations=cfg.normalize_observations,
            network_factory=network_factory,
            num_evals=cfg.num_evals,
            num_eval_envs=cfg.num_eval_envs,
            deterministic_eval=cfg.deterministic_eval,
            run_evals=cfg.run_evals,
            seed=cfg.seed,
            progress_fn=progress_fn,
            policy_params_fn=policy_params_fn,
            restore_params=restore,
        )
