"""Off-policy hyperparameters: `OffPolicyConfig`, named presets, per-algorithm settings.

Semantics of the loop counters (see vkhex.learn.agents.offpolicy): one iteration = one
vectorized env step of `num_envs` envs followed by `grad_updates_per_step`
gradient steps of `batch_size` samples each. Table 2's "update frequency 1,
gradient steps 1" (SB3 `train_freq=1, gradient_steps=1`) is `num_envs=1,
grad_updates_per_step=1`; with N envs the vectorized step counts as one step, so
there is one gradient step per N transitions (`utd == 1/N`).
"""

import dataclasses
from typing import Any

from vkhex.learn.agents.networks import OffPolicyNetworks, make_networks

ALGORITHMS = ("sac", "td3", "ddpg")


@dataclasses.dataclass(frozen=True)
class OffPolicyConfig:
    """Off-policy training hyperparameters; the defaults are the paper's Table 2 (SAC)."""

    algorithm: str = "sac"  # one of ALGORITHMS
    # Run size. The paper does not state a run length; SAC converges after ~150k steps (Fig. 8).
    num_envs: int = 1
    num_timesteps: int = 300_000
    episode_length: int = 1000  # env steps (decisions); trainers set env.episode_steps
    action_repeat: int = 1
    seed: int = 0
    # Optimization (Table 2: lr 3e-4, discount 0.99, buffer 1e5, 1 update per step).
    actor_learning_rate: float = 3e-4
    critic_learning_rate: float = 3e-4
    alpha_learning_rate: float = 3e-4
    discount: float = 0.99  # per 100 Hz tick (wrappers.decision_discount)
    tau: float = 0.005  # not in Table 2: Stable-Baselines3 default
    batch_size: int = 256  # not in Table 2: Stable-Baselines3 default
    buffer_size: int = 100_000
    grad_updates_per_step: int = 1
    learning_starts: int = 100  # not in Table 2: Stable-Baselines3 default
    reward_scale: float = 1.0
    # SAC. alpha: fixed entropy coefficient (Table 2: 0.005); None tunes it automatically.
    alpha: float | None = 0.005
    init_alpha: float = 1.0  # start value when alpha is None
    target_entropy: float | None = None  # None: -action_size
    log_std_min: float = -20.0
    log_std_max: float = 2.0
    # TD3 / DDPG (ignored by SAC). Set per algorithm by ALGORITHM_SETTINGS.
    policy_delay: int = 1
    exploration_noise: float = 0.1  # Gaussian sigma on the [-1, 1] action
    # Not in Table 2: correlation over consecutive decisions of each env's exploration
    # noise (SAC's reparameterisation noise, TD3 / DDPG's action noise), an AR(1) process
    # eps' = rho eps + sqrt(1 - rho^2) z with unit marginal variance, so each decision's
    # noise has the std of white noise but a deviation persists for ~(1 + rho) / (1 - rho)
    # decisions. 0 = white noise (the plain algorithms). Why (issue 12, eval.critic_probe):
    # a gait change pays only once it is held for several decisions, and white noise never
    # holds one, so the critic has no data in other gaits (Eberhard et al. 2023: temporally
    # correlated noise for off-policy exploration).
    exploration_correlation: float = 0.0
    target_noise: float = 0.0
    target_noise_clip: float = 0.5
    # Networks (Table 2: policy [256, 256] tanh, critic [400, 300]).
    actor_hidden_sizes: tuple[int, ...] = (256, 256)
    actor_activation: str = "tanh"
    critic_hidden_sizes: tuple[int, ...] = (400, 300)
    critic_activation: str = "relu"
    num_critics: int = 2
    # Not in Table 2: std of the actor's output layer at init relative to lecun normal
    # (1.0 = flax's default). Small values start the policy at the zero action, which
    # under the cpu/fast presets' gait prior is a walking tripod; with 1.0 the initial
    # policy's mean actions are ~+-0.5 (offsets a quarter cycle off the tripod's) and it
    # falls. Andrychowicz et al. 2021 (what matters in on-policy RL) recommend 0.01.
    actor_init_scale: float = 1.0
    # Not in Table 2 (SB3 / the paper: the log-std output starts near 0, std ~1): SAC's
    # pre-tanh exploration std at init. The cpu/fast presets start at EXPLORATION_STD
    # (below); the entropy target then only lowers it.
    init_std: float = 1.0
    # Not in Table 2: weight of losses.prior_penalty, a pull of the actor's action toward
    # 0 (the gait prior's gait) in units of |Q|; 0 = the plain algorithms. Measured (cpu
    # preset, 260k CPU steps): without it SAC's and TD3's first updates wreck the prior
    # (eval return 4082 -> 1700-2500 within 20k steps, no checkpoint tracks); with 0.5
    # every SAC checkpoint tracks 0.1-0.4 m/s and the return stays 3970-4170.
    actor_prior_weight: float = 0.0
    # Not in Table 2: the action entries the actor produces as angles, wrapped onto
    # [-1, 1) instead of squashed by tanh, which the critic reads as (cos, sin)
    # (agents.networks). () = tanh on all (SB3's SAC / TD3, and every run before this
    # key). The cpu/fast presets use PERIODIC_OFFSETS, the phase offsets (why: networks).
    periodic_entries: tuple[int, ...] = ()
    # Not in Table 2: greedy action search in the actor update (losses.search_penalty):
    # per batch state, actor_search uniform candidates over the whole action space and
    # actor_search perturbations (std actor_search_std) of the best; where the critic's
    # min-Q ranks one above the actor's mode, the actor is pulled toward it with weight
    # actor_search_weight (units of |Q|). 0 = the plain algorithms. Why (issue 12,
    # eval.critic_probe on SAC from scratch with periodic offsets, 40k CPU decisions):
    # its critic ranked a rhythmic gait above the policy's action at 0.1 / 0.3 / 0.5 m/s,
    # while the gradient at the policy's action pointed to lower duty at every speed
    # (dQ/d duty -0.5 to -0.7): the actor climbs its own hill of Q, not the critic's best.
    actor_search: int = 0
    actor_search_weight: float = 0.5
    actor_search_std: float = 0.1
    # Not in Table 2: running mean/std normalization of observations (vkhex addition).
    normalize_observations: bool = True
    # Not in Table 2: the policy that is evaluated, checkpointed and exported is the
    # actor's Polyak average (rate tau per actor update) instead of the online actor:
    # TD3 / DDPG's own target actor; SAC, which has none, keeps one in the same slot
    # (TrainState.target_actor_params). Exploration and the losses are unchanged. Why
    # (issue 12, twenty-fourth session): the off-policy learners' misses are a newest
    # checkpoint's steady speed error at one or two low commands while the checkpoints
    # around it walk (TD3 cpu seed 1: walks at 32k / 36k, 19-20 % slow at 0.15-0.2 m/s at
    # 40k; seed 2: 15 % fast at 0.1 at 32k); the target actors saved in the checkpoints
    # of TD3 seeds 0-2 and DDPG seeds 1 / 2 (cpu, 32k / 36k / 40k) walk at 15 of 15
    # (walking test, randomized, 3 seeds), the online actors at 13 of 15
    # (eval/results/target_actor_td3_ddpg_cpu_relvel_step019.json,
    # docs/results/cpu_s24_target_actor/). False = the plain algorithms; on in the cpu
    # preset (fast: not yet measured on the GPU).
    deploy_average: bool = False
    # Evaluation with the deterministic policy on a separate env, every eval_every env steps.
    eval_every: int = 10_000
    num_eval_envs: int = 16

    def __post_init__(self):
        if self.algorithm not in ALGORITHMS:
            raise ValueError(f"algorithm {self.algorithm!r} not in {ALGORITHMS}")
        if self.buffer_size < self.num_envs:
            raise ValueError("buffer_size must hold at least one vectorized step")
        if min(self.num_critics, self.policy_delay, self.grad_updates_per_step) < 1:
            raise ValueError("num_critics, policy_delay and grad_updates_per_step must be >= 1")

    @property
    def steps_per_iteration(self) -> int:
        """Env transitions collected by one loop iteration."""
        return self.num_envs * self.action_repeat

    @property
    def utd(self) -> float:
        """Gradient steps per env transition."""
        return self.grad_updates_per_step / self.steps_per_iteration

    @property
    def replay_ratio(self) -> float:
        """Sampled transitions per collected transition."""
        return self.grad_updates_per_step * self.batch_size / self.steps_per_iteration


# Learning rate of the cpu/fast presets (Table 2: 3e-4). Measured on issue 12's bandit
# model of the half-cycle decision (toy, no physics, gamma 0.7): lr 3e-4 reached a
# velocity penalty of -0.30 after 10k decisions, 1e-3 -0.28 by 8k (converged); with a
# decision every half cycle a run sees 35x fewer transitions than at 100 Hz (70x with
# the default decision per cycle).
FAST_LEARNING_RATE = 1e-3

# Discount per 100 Hz tick of the off-policy cpu preset (Table 2: 0.99): 0.995^70 = 0.70
# per decision of a gait cycle, a horizon of ~3 decisions (~2.4 s) instead of 0.99's ~2
# (0.49 per decision). Why: eval.critic_probe on a CPU SAC run at 0.99 (eleventh session,
# seed 3, 20k decisions, eval/results/critic_probe_sac_cpu_default_seed3_20k.json) found
# holding the wave-like gait worth more than the policy at 0.1 m/s (11.46 against 11.29)
# but one decision of it, then the policy, worth less (10.67 against 11.54): a gait switch
# takes about a second (the offsets slew), longer than the horizon, so the one-decision
# improvement the actor climbs never reaches the better gait. Measured (SAC cpu preset,
# 20k decisions, seeds 0-4): at 0.995 every seed has a checkpoint walking 0.1-0.6 m/s
# within 15 % (first at 398-741 s), 3 of 5 end so; at 0.99 3 of 4 seeds had one, 1 of 4
# ended so (eval/results/track_sac_cpu_*seed*.json). The fast preset keeps 0.99
# (its SAC walked in 248 s on an H200; 0.995 not measured there).
CPU_DISCOUNT = 0.995

# Pre-tanh exploration std at init of the cpu/fast presets (SAC's init_std, PPO's
# init_std; TD3 / DDPG explore with exploration_noise 0.1). The policy's own noise
# changes what the reward ranks best. Measured with eval.gait_landscape --action_noise
# (a fresh draw every decision around each fixed gait; randomized models, 4 seeds;
# eval/results/gait_landscape_noise{0.3,0.7}.json): at std 0.3 the best action still
# walks at the command at 0.1 / 0.3 / 0.5 m/s, ahead of stepping in place by 0.29 / 0.76 /
# 1.18 per decision; at 0.7 (about the initial std of SB3's SAC, 1, and of Brax's PPO,
# 0.69) stepping in place ranks first at 0.1 m/s and the best actions at 0.3 / 0.5 m/s
# walk 0.23 / 0.27 m/s while the tripod at 0.5 falls in 1 of 4. A policy that starts at
# std ~1 learns the value of its own noisy gait first: the SAC runs from scratch of
# issue 12 (CPU, 40k decisions, init std ~1) ended at the minimum duty, stepping in
# place or walking <= 0.3 m/s. At 0.3 SAC walks 0.26-0.34 m/s at 0.3-0.6 m/s commands, but
# its duty still saturates at 0.15: one cause, not the only one (README).
EXPLORATION_STD = 0.3

# The action entries that are angles under the env's default "spaced" offset basis: its
# two lags (gait.periodic_entries; its residuals are bounded). With
# --env.gait.offset_basis=legs all five offsets are angles: --agent.periodic_entries='(1,2,3,4,5)'
# wraps them all (these two alone are allowed too).
PERIODIC_OFFSETS: tuple[int, ...] = (1, 2)

PRESETS: dict[str, OffPolicyConfig] = {
    # Table 2 with one env: exactly one gradient step of 256 samples per env step.
    "paper": OffPolicyConfig(),
    # The 2-core CPU default (`python -m train.sac` with no flags), from scratch (standard
    # initialisation, no pull toward any gait): 32 envs, several gradient steps per
    # vectorized decision (one decision of 32 envs is 11.2k physics steps on the CPU, the
    # gradient steps are cheap beside it), sized for about 15 minutes on 2 cores: 20k
    # decisions of a gait cycle each (the env's decision.cycles = 1; 10.5-15 min measured,
    # SAC, seeds 0-4, eleventh session), a discount of CPU_DISCOUNT.
    "cpu": OffPolicyConfig(
        num_envs=32,
        num_timesteps=20_000,
        batch_size=256,
        grad_updates_per_step=8,
        learning_starts=2_048,
        discount=CPU_DISCOUNT,
        actor_learning_rate=FAST_LEARNING_RATE,
        critic_learning_rate=FAST_LEARNING_RATE,
        alpha_learning_rate=FAST_LEARNING_RATE,
        alpha=None,
        init_alpha=0.1,
        init_std=EXPLORATION_STD,
        periodic_entries=PERIODIC_OFFSETS,
        eval_every=4_000,
        num_eval_envs=8,
        deploy_average=True,
    ),
    # Thousands of GPU envs, from scratch: large batches, many updates per vectorized
    # decision (a decision of 2048 envs is 717k physics steps, against a few ms per
    # gradient step; SAC measured 2,900 decisions/s with its 32 steps on an H200), a
    # buffer holding ~500 vectorized decisions, automatic entropy tuning; an evaluation
    # every 50 vectorized decisions (~35 s of training on that H200).
    "fast": OffPolicyConfig(
        num_envs=2048,
        num_timesteps=3_000_000,
        batch_size=4096,
        grad_updates_per_step=32,
        buffer_size=1 << 20,
        learning_starts=32_768,
        actor_learning_rate=FAST_LEARNING_RATE,
        critic_learning_rate=FAST_LEARNING_RATE,
        alpha_learning_rate=FAST_LEARNING_RATE,
        tau=0.01,
        alpha=None,
        init_alpha=0.1,
        init_std=EXPLORATION_STD,
        periodic_entries=PERIODIC_OFFSETS,
        eval_every=102_400,
        num_eval_envs=256,
        # deploy_average stays off here until measured on the GPU (its evidence is the
        # cpu preset's; the GPU runs keep no training state to probe their target actors).
    ),
}

# Per-algorithm settings applied over a preset by make_config.
ALGORITHM_SETTINGS: dict[str, dict[str, Any]] = {
    "sac": {"num_critics": 2, "policy_delay": 1, "target_noise": 0.0},
    # Fujimoto et al. 2018: twin critics, delayed actor, target smoothing 0.2 clipped at 0.5.
    "td3": {"num_critics": 2, "policy_delay": 2, "target_noise": 0.2, "target_noise_clip": 0.5},
    "ddpg": {"num_critics": 1, "policy_delay": 1, "target_noise": 0.0},
}


# The CPU budget of the deterministic-actor learners: TD3 and DDPG (a Gaussian action
# noise instead of SAC's entropy-tuned policy) need twice SAC's 20k decisions on the `cpu`
# preset. Measured from scratch on the 2-core VM, walking test of issue 12 (0.1-0.6 m/s
# every 0.05 within 15 %, no fall, randomized models, 3 seeds): at 20k decisions 1 of 6
# runs had a walking checkpoint (eleventh session, an earlier reward); at 40k under the
# seventeenth session's reward and step bound all 6 have one, the first at 32k-36k, and
# the newest walks in DDPG seeds 0-2 and TD3 seeds 0 / 2 (TD3 seed 1's is 19-20 % slow at
# 0.15-0.2 m/s; eighteenth session, docs/learning.md).
CPU_DETERMINISTIC_DECISIONS = 40_000

# Per-(preset, algorithm) settings applied after ALGORITHM_SETTINGS.
PRESET_ALGORITHM_SETTINGS: dict[tuple[str, str], dict[str, Any]] = {
    ("cpu", "td3"): {"num_timesteps": CPU_DETERMINISTIC_DECISIONS},
    ("cpu", "ddpg"): {"num_timesteps": CPU_DETERMINISTIC_DECISIONS},
}


def make_config(preset: str = "paper", algorithm: str = "sac", **overrides: Any) -> OffPolicyConfig:
    """PRESETS[preset] with ALGORITHM_SETTINGS[algorithm], then
    PRESET_ALGORITHM_SETTINGS[(preset, algorithm)], then `overrides` applied."""
    settings = {
        **ALGORITHM_SETTINGS[algorithm],
        **PRESET_ALGORITHM_SETTINGS.get((preset, algorithm), {}),
        **overrides,
    }
    return dataclasses.replace(PRESETS[preset], algorithm=algorithm, **settings)


def networks_from_config(
    config: OffPolicyConfig, obs_size: int, action_size: int, actor_obs_size: int | None = None
) -> OffPolicyNetworks:
    """actor_obs_size: see ``OffPolicyNetworks`` (a privileged critic's env)."""
    return make_networks(
        obs_size,
        action_size,
        stochastic=config.algorithm == "sac",
        actor_hidden_sizes=config.actor_hidden_sizes,
        critic_hidden_sizes=config.critic_hidden_sizes,
        actor_activation=config.actor_activation,
        critic_activation=config.critic_activation,
        num_critics=config.num_critics,
        normalize_observations=config.normalize_observations,
        log_std_min=config.log_std_min,
        log_std_max=config.log_std_max,
        exploration_noise=config.exploration_noise,
        actor_obs_size=actor_obs_size,
        actor_init_scale=config.actor_init_scale,
        init_std=config.init_std,
        periodic_entries=config.periodic_entries,
    )
