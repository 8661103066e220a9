"""Actor and critic networks shared by the off-policy agents (SAC, TD3, DDPG).

Actions live in [-1, 1]^A (the env maps them to physical units). Observations are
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


class Critic(nn.Module):
    """`num_critics` independent Q MLPs on concat(obs, action) -> [..., num_critics]."""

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


def tanh_gaussian_log_prob(pre_tanh: jax.Array, mean: jax.Array, log_std: jax.Array) -> jax.Array:
    """log pi(tanh(u)) of a tanh-squashed diagonal Gaussian.

    Args:
      pre_tanh: u, [..., A] sample before squashing.
      mean, log_std: [..., A] Gaussian parameters.
    Returns:
      [...] log density of a = tanh(u), including the tanh Jacobian.
    """
    z = (pre_tanh - mean) * jp.exp(-log_std)
    gauss = -0.5 * z**2 - log_std - 0.5 * jp.log(2.0 * jp.pi)
    # log(1 - tanh(u)^2) written without cancellation for large |u|.
    log_det = 2.0 * (jp.log(2.0) - pre_tanh - jax.nn.softplus(-2.0 * pre_tanh))
    return jp.sum(gauss - log_det, axis=-1)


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

    def init(self, key: jax.Array) -> tuple[Params, Params]:
        """Returns (actor_params, critic_params)."""
        k_actor, k_critic = jax.random.split(key)
        obs = jp.zeros((1, self.obs_size))
        act = jp.zeros((1, self.action_size))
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
        return self.critic.apply(params, self.preprocess(normalizer, obs), action)

    def gaussian(self, out: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Splits stochastic actor output [..., 2A] into (mean, clipped log_std)."""
        mean, log_std = jp.split(out, 2, axis=-1)
        log_std = log_std + self.log_std_offset
        return mean, jp.clip(log_std, self.log_std_min, self.log_std_max)

    def mode(self, out: jax.Array) -> jax.Array:
        """Deterministic action [..., A] in [-1, 1] from actor output."""
        if self.stochastic:
            return jp.tanh(self.gaussian(out)[0])
        return jp.tanh(out)

    def sample(self, out: jax.Array, key: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Reparameterized SAC sample: (action [..., A], log_prob [...])."""
        mean, log_std = self.gaussian(out)
        u = mean + jp.exp(log_std) * jax.random.normal(key, mean.shape)
        return jp.tanh(u), tanh_gaussian_log_prob(u, mean, log_std)

    def explore(self, out: jax.Array, key: jax.Array) -> jax.Array:
        """Behaviour action [..., A]: SAC sample, or TD3/DDPG mode + N(0, sigma) clipped."""
        return self.explore_with(out, jax.random.normal(key, out.shape[:-1] + (self.action_size,)))

    def explore_with(self, out: jax.Array, eps: jax.Array) -> jax.Array:
        """``explore`` with its standard normal noise eps [..., A] given (correlated
        exploration draws eps outside)."""
        if self.stochastic:
            mean, log_std = self.gaussian(out)
            return jp.tanh(mean + jp.exp(log_std) * eps)
        return jp.clip(jp.tanh(out) + self.exploration_noise * eps, -1.0, 1.0)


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
) -> OffPolicyNetworks:
    """Builds the actor/critic pair; activation names are keys of ACTIVATIONS.

    actor_init_scale: std of the actor's output layer at init relative to lecun
    normal; near 0 the initial policy is the zero action (a gait prior's gait).
    init_std: SAC's pre-tanh std at init (``log_std_offset = log(init_std)``)."""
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
