"""Actor and critic networks shared by the off-policy agents (SAC, TD3, DDPG).

Actions live in [-1, 1]^A (the env maps them to physical units). The actor's outputs
become actions through ``squash``: tanh, except on the ``periodic_entries`` (the env's
angle entries, ``gait.periodic_entries``: the phase offsets), which are wrapped onto
[-1, 1) instead, and the critic reads those as (cos pi a, sin pi a) (``action_features``).
Why (issue 12): a tanh maps the offsets' circle onto an interval whose two saturated ends
are the same offset (the seam) for every leg. From scratch, TD3 and DDPG ended with all
five offset actions at those ends (every realized offset 0.08 = the seam: six legs in
phase, stepping in place at 0.005 m/s) and SAC with all five within ~0.12 cycle of it
(``eval/results/track_*_scratch_*.json``); a wrapped angle has no ends to saturate in,
and no seam that a gradient step cannot cross. Observations are
normalized inside every apply function with Brax's running statistics, so the
replay buffer stores raw observations and the exported policy needs only
`(normalizer_params, actor_params)`.
"""

import dataclasses
import math
from collections.abc import Callable, Sequence
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jp
from brax.training.acme import running_statistics

ActivationFn = Callable[[jax.Array], jax.Array]
Params = Any
NormalizerParams = running_statistics.RunningStatisticsState
# (normalizer_params, actor_params): everything a policy needs at inference.
PolicyParams = tuple[NormalizerParams, Params]
Policy = Callable[[jax.Array, jax.Array], tuple[jax.Array, dict]]

ACTIVATIONS: dict[str, ActivationFn] = {
    "tanh": nn.tanh,
    "relu": nn.relu,
    "elu": nn.elu,
    "silu": nn.silu,
}


class MLP(nn.Module):
    """Dense layers with `activation` between them and a linear output layer."""

    hidden_sizes: Sequence[int]
    out_size: int
    activation: ActivationFn
    # Std of the output layer's init relative to flax's lecun normal (1.0: the same).
    final_init_scale: float = 1.0

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for size in self.hidden_sizes:
            x = self.activation(nn.Dense(size)(x))
        init = nn.initializers.variance_scaling(
            self.final_init_scale**2, "fan_in", "truncated_normal"
        )
        return nn.Dense(self.out_size, kernel_init=init)(x)


# Largest std of SAC's Gaussian on a periodic entry. Its entropy there is the Gaussian's,
# 0.5 log(2 pi e) + log std, which grows without bound while a wrapped Gaussian's stops at
# log 2 (uniform on the period-2 circle); at std 0.5 the two agree (0.73 vs 0.69) and the
# density's error from ignoring the other windings is exp(-8), 3e-4. Measured without the
# cap (SAC from scratch, cpu preset): the offsets' std went to log_std_max (7.4, uniform
# offsets) within 8k decisions, entropy 14.8 against the target -7, and the automatic
# alpha then fell for the rest of the run.
PERIODIC_STD_MAX = 0.5


def wrap_unit(x: jax.Array) -> jax.Array:
    """x onto [-1, 1) with period 2 (a sawtooth; its derivative is 1 almost everywhere)."""
    return jp.mod(x + 1.0, 2.0) - 1.0


def periodic_mask(size: int, periodic: Sequence[int]) -> jax.Array:
    """[size] bool, True on the ``periodic`` entries."""
    return jp.zeros((size,), bool).at[jp.asarray(tuple(periodic), jp.int32)].set(True)


def squash(u: jax.Array, periodic: Sequence[int] = ()) -> jax.Array:
    """Action [..., A] of actor values u [..., A]: tanh(u), and wrap_unit(u) on the
    ``periodic`` entries."""
    if not periodic:
        return jp.tanh(u)
    return jp.where(periodic_mask(u.shape[-1], periodic), wrap_unit(u), jp.tanh(u))


def action_features(action: jax.Array, periodic: Sequence[int] = ()) -> jax.Array:
    """What the critic reads of an action [..., A]: the bounded entries as they are, then
    (cos pi a, sin pi a) of each ``periodic`` entry, so Q is continuous round the circle
    (a = -1 and +1 are one action). [..., A + len(periodic)]."""
    if not periodic:
        return action
    idx = jp.asarray(tuple(periodic), jp.int32)
    keep = jp.asarray([i for i in range(action.shape[-1]) if i not in periodic], jp.int32)
    angle = jp.pi * action[..., idx]
    return jp.concatenate([action[..., keep], jp.cos(angle), jp.sin(angle)], axis=-1)


class Critic(nn.Module):
    """`num_critics` independent Q MLPs on concat(obs, action features) -> [..., num_critics]."""

    hidden_sizes: Sequence[int]
    activation: ActivationFn
    num_critics: int

    @nn.compact
    def __call__(self, obs: jax.Array, action: jax.Array) -> jax.Array:
        x = jp.concatenate([obs, action], axis=-1)
        qs = [
            MLP(self.hidden_sizes, 1, self.activation, name=f"q{i}")(x)[..., 0]
            for i in range(self.num_critics)
        ]
        return jp.stack(qs, axis=-1)


def tanh_gaussian_log_prob(
    pre_tanh: jax.Array, mean: jax.Array, log_std: jax.Array, periodic: Sequence[int] = ()
) -> jax.Array:
    """log pi(squash(u)) of a squashed diagonal Gaussian.

    Args:
      pre_tanh: u, [..., A] sample before squashing.
      mean, log_std: [..., A] Gaussian parameters.
      periodic: entries squashed by ``wrap_unit`` (Jacobian 1). Their density is the
        Gaussian's, not the wrapped Gaussian's sum over windings
        (``wrapped_normal_log_prob``, which PPO's option uses): exact to within
        exp(-2 / std^2) relative, i.e. 2e-9 at std 0.45, 2 % at std 0.7 (the period is 2).
    Returns:
      [...] log density of a = squash(u), including the tanh Jacobian.
    """
    z = (pre_tanh - mean) * jp.exp(-log_std)
    gauss = -0.5 * z**2 - log_std - 0.5 * jp.log(2.0 * jp.pi)
    # log(1 - tanh(u)^2) written without cancellation for large |u|.
    log_det = 2.0 * (jp.log(2.0) - pre_tanh - jax.nn.softplus(-2.0 * pre_tanh))
    if periodic:
        log_det = jp.where(periodic_mask(pre_tanh.shape[-1], periodic), 0.0, log_det)
    return jp.sum(gauss - log_det, axis=-1)


# Periods on each side of the nearest image summed by ``wrapped_normal_log_prob``: the
# first image left out is at least 2 * (WRAP_TERMS + 1) - 1 = 7 away, its density e^(-24.5)
# at a std of 1 (PPO's largest lag std measured: 1.09, vkhex.learn.ppo); at 1.5 about
# 2e-5 of the nearest term (tests/test_train_cli.py integrates it).
WRAP_TERMS = 3


def wrapped_normal_log_prob(x, loc, scale, terms: int = WRAP_TERMS):
    """log density on the circle [-1, 1) (period 2) of the normal N(loc, scale) wrapped
    onto it, at x: log sum_k N(wrap(x - loc) + 2k; 0, scale), k = -terms..terms. The same
    for x or loc moved by a whole period."""
    d = wrap_unit(x - loc)[..., None] + 2.0 * jp.arange(-terms, terms + 1, dtype=x.dtype)
    z = d / jp.asarray(scale)[..., None]
    return jax.nn.logsumexp(-0.5 * z * z, axis=-1) - jp.log(scale) - 0.5 * math.log(2 * math.pi)


@dataclasses.dataclass(frozen=True)
class OffPolicyNetworks:
    """Actor and critic modules plus the action-distribution logic.

    `stochastic=True` (SAC): the actor outputs [mean, log_std] (2A) of a
    tanh-squashed Gaussian. `stochastic=False` (TD3/DDPG): the actor outputs A
    pre-tanh values of a deterministic policy.
    """

    actor: nn.Module
    critic: nn.Module
    obs_size: int
    action_size: int
    stochastic: bool
    normalize_observations: bool
    log_std_min: float
    log_std_max: float
    exploration_noise: float
    # SAC: added to the actor's log-std output before the clip, so the initial policy's
    # std is about exp(log_std_offset) (the output layer starts near 0); 0 = SB3's.
    log_std_offset: float = 0.0
    # Asymmetric actor-critic: the actor reads only the first actor_obs_size entries of
    # the observation (the policy's own input), the critic all obs_size. None: all.
    actor_obs_size: int | None = None
    # Action entries squashed by wrap_unit instead of tanh (module docstring); () = all tanh.
    periodic_entries: tuple[int, ...] = ()

    def init(self, key: jax.Array) -> tuple[Params, Params]:
        """Returns (actor_params, critic_params)."""
        k_actor, k_critic = jax.random.split(key)
        obs = jp.zeros((1, self.obs_size))
        act = action_features(jp.zeros((1, self.action_size)), self.periodic_entries)
        return self.actor.init(k_actor, self._actor_input(obs)), self.critic.init(
            k_critic, obs, act
        )

    def _actor_input(self, obs: jax.Array) -> jax.Array:
        return obs if self.actor_obs_size is None else obs[..., : self.actor_obs_size]

    def preprocess(self, normalizer: NormalizerParams, obs: jax.Array) -> jax.Array:
        if not self.normalize_observations:
            return obs
        return running_statistics.normalize(obs, normalizer)

    def actor_apply(
        self, normalizer: NormalizerParams, params: Params, obs: jax.Array
    ) -> jax.Array:
        """obs: [..., O] raw -> [..., 2A] (stochastic) or [..., A] actor outputs.

        With ``actor_obs_size`` K, obs may also be just the actor's [..., K] (the
        normalizer then holds K entries too: ``actor_policy_params``)."""
        return self.actor.apply(params, self._actor_input(self.preprocess(normalizer, obs)))

    def critic_apply(
        self, normalizer: NormalizerParams, params: Params, obs: jax.Array, action: jax.Array
    ) -> jax.Array:
        """obs: [..., O] raw, action: [..., A] in [-1, 1] -> Q: [..., num_critics]."""
        features = action_features(action, self.periodic_entries)
        return self.critic.apply(params, self.preprocess(normalizer, obs), features)

    def gaussian(self, out: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Splits stochastic actor output [..., 2A] into (mean, clipped log_std); on the
        periodic entries log_std is clipped at log(PERIODIC_STD_MAX)."""
        mean, log_std = jp.split(out, 2, axis=-1)
        log_std = log_std + self.log_std_offset
        log_std = jp.clip(log_std, self.log_std_min, self.log_std_max)
        if self.periodic_entries:
            mask = periodic_mask(log_std.shape[-1], self.periodic_entries)
            log_std = jp.where(mask, jp.minimum(log_std, math.log(PERIODIC_STD_MAX)), log_std)
        return mean, log_std

    def mode(self, out: jax.Array) -> jax.Array:
        """Deterministic action [..., A] in [-1, 1] from actor output."""
        if self.stochastic:
            return squash(self.gaussian(out)[0], self.periodic_entries)
        return squash(out, self.periodic_entries)

    def sample(self, out: jax.Array, key: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Reparameterized SAC sample: (action [..., A], log_prob [...])."""
        mean, log_std = self.gaussian(out)
        u = mean + jp.exp(log_std) * jax.random.normal(key, mean.shape)
        p = self.periodic_entries
        return squash(u, p), tanh_gaussian_log_prob(u, mean, log_std, p)

    def explore(self, out: jax.Array, key: jax.Array) -> jax.Array:
        """Behaviour action [..., A]: SAC sample, or TD3/DDPG mode + N(0, sigma) clipped."""
        return self.explore_with(out, jax.random.normal(key, out.shape[:-1] + (self.action_size,)))

    def explore_with(self, out: jax.Array, eps: jax.Array) -> jax.Array:
        """``explore`` with its standard normal noise eps [..., A] given (correlated
        exploration draws eps outside)."""
        p = self.periodic_entries
        if self.stochastic:
            mean, log_std = self.gaussian(out)
            return squash(mean + jp.exp(log_std) * eps, p)
        return perturb(squash(out, p), self.exploration_noise * eps, p)


def perturb(action: jax.Array, noise: jax.Array, periodic: Sequence[int] = ()) -> jax.Array:
    """action + noise, clipped to [-1, 1], or wrapped onto [-1, 1) on the ``periodic``
    entries (TD3 / DDPG exploration and target smoothing)."""
    moved = action + noise
    if not periodic:
        return jp.clip(moved, -1.0, 1.0)
    return jp.where(
        periodic_mask(action.shape[-1], periodic), wrap_unit(moved), jp.clip(moved, -1.0, 1.0)
    )


def make_networks(
    obs_size: int,
    action_size: int,
    *,
    stochastic: bool,
    actor_hidden_sizes: Sequence[int],
    critic_hidden_sizes: Sequence[int],
    actor_activation: str,
    critic_activation: str,
    num_critics: int,
    normalize_observations: bool,
    log_std_min: float,
    log_std_max: float,
    exploration_noise: float,
    actor_obs_size: int | None = None,
    actor_init_scale: float = 1.0,
    init_std: float = 1.0,
    periodic_entries: Sequence[int] = (),
) -> OffPolicyNetworks:
    """Builds the actor/critic pair; activation names are keys of ACTIVATIONS.

    actor_init_scale: std of the actor's output layer at init relative to lecun
    normal; near 0 the initial policy is the zero action (a gait prior's gait).
    init_std: SAC's pre-tanh std at init (``log_std_offset = log(init_std)``).
    periodic_entries: action entries wrapped instead of tanh-squashed (module docstring)."""
    if any(not 0 <= int(i) < action_size for i in periodic_entries):
        raise ValueError(
            f"periodic_entries {tuple(periodic_entries)} outside {action_size} actions"
        )
    actor_out = 2 * action_size if stochastic else action_size
    return OffPolicyNetworks(
        actor=MLP(
            tuple(actor_hidden_sizes),
            actor_out,
            ACTIVATIONS[actor_activation],
            final_init_scale=actor_init_scale,
        ),
        critic=Critic(tuple(critic_hidden_sizes), ACTIVATIONS[critic_activation], num_critics),
        obs_size=obs_size,
        action_size=action_size,
        stochastic=stochastic,
        normalize_observations=normalize_observations,
        log_std_min=log_std_min,
        log_std_max=log_std_max,
        exploration_noise=exploration_noise,
        log_std_offset=math.log(init_std),
        actor_obs_size=actor_obs_size,
        periodic_entries=tuple(int(i) for i in periodic_entries),
    )


def actor_policy_params(params: PolicyParams, actor_obs_size: int | None) -> PolicyParams:
    """(normalizer, actor) cut to the actor's own input: what a deployed policy needs.

    The running statistics are per entry, so the first K entries' statistics are
    exactly those of the actor's input.
    """
    if actor_obs_size is None:
        return params
    normalizer, actor_params = params
    k = actor_obs_size
    cut = normalizer.replace(
        mean=normalizer.mean[..., :k],
        std=normalizer.std[..., :k],
        summed_variance=normalizer.summed_variance[..., :k],
    )
    return cut, actor_params


def make_inference_fn(networks: OffPolicyNetworks) -> Callable[..., Policy]:
    """Brax-style `make_policy(params, deterministic=True) -> policy(obs, key)`."""

    def make_policy(params: PolicyParams, deterministic: bool = True) -> Policy:
        normalizer, actor_params = params

        def policy(obs: jax.Array, key: jax.Array) -> tuple[jax.Array, dict]:
            out = networks.actor_apply(normalizer, actor_params, obs)
            if deterministic:
                return networks.mode(out), {}
            return networks.explore(out, key), {}

        return policy

    return make_policy


def deterministic_policy(
    networks: OffPolicyNetworks, params: PolicyParams
) -> Callable[[jax.Array], jax.Array]:
    """fn(obs [..., O] raw) -> action [..., A] in [-1, 1]; normalization included."""
    normalizer, actor_params = params
    return lambda obs: networks.mode(networks.actor_apply(normalizer, actor_params, obs))
