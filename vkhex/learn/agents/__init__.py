"""Off-policy agents (SAC, TD3, DDPG) for vectorized Brax envs.

Modules: `config` (OffPolicyConfig, PRESETS), `networks`, `losses`, `replay`,
`wrappers` (env wrapping), `offpolicy` (make_train, make_evaluator, train).
"""

from vkhex.learn.agents.config import (
    ALGORITHM_SETTINGS,
    ALGORITHMS,
    PRESETS,
    OffPolicyConfig,
    make_config,
    networks_from_config,
)
from vkhex.learn.agents.networks import (
    OffPolicyNetworks,
    actor_policy_params,
    deterministic_policy,
    make_inference_fn,
    make_networks,
)
from vkhex.learn.agents.offpolicy import TrainState, make_evaluator, make_train, train
from vkhex.learn.agents.wrappers import (
    FinalObsAutoResetWrapper,
    PrivilegedObsWrapper,
    flatten_privileged,
    observation_sizes,
    transition_from_step,
    wrap_env,
)

__all__ = [
    "ALGORITHMS",
    "ALGORITHM_SETTINGS",
    "PRESETS",
    "FinalObsAutoResetWrapper",
    "PrivilegedObsWrapper",
    "OffPolicyConfig",
    "OffPolicyNetworks",
    "TrainState",
    "actor_policy_params",
    "deterministic_policy",
    "make_config",
    "make_evaluator",
    "make_inference_fn",
    "make_networks",
    "make_train",
    "flatten_privileged",
    "observation_sizes",
    "networks_from_config",
    "train",
    "transition_from_step",
    "wrap_env",
]
