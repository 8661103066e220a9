"""Reward terms of paper eq. 15, as pure functions, evaluated once per policy decision.

    r = r_balance + w1 r_vel + w2 r_energy + w3 r_joint + w4 r_rp
        (+ w5 r_action_rate + w6 r_clearance)

Sign convention (SPEC §3): the printed eqs. 11, 13 and 14 are exponentials that
are largest at ZERO error, yet carry negative weights w1..w4, so as printed they
would punish good behaviour. vkhex keeps the paper's weights and makes every
penalty term zero at perfect behaviour and growing with the error:

    r_vel    = 1 - exp(-k ||v_cmd - v||^2)    (eq. 11, vel_kernel "gauss", the paper's)
             = 1 - exp(-|e_along| / (r max(|v_cmd|, v_0)))   (vkhex's default: laplace,
               vel_norm "along", vel_sigma_relative r = 0.5, vel_sigma_floor v_0 = 0.1)
    r_energy = sum_i |tau_i omega_i| / (m g max(v_ref, v_guard))    (eq. 12, CoT)
    r_joint  = 2 - exp(-p ||dq||^2) - exp(-q ||dqd||^2)             (eq. 13)
    r_rp     = 1 - exp(-beta ||omega_base||^2)                      (eq. 14)
    r_action_rate = mean_j d(a_j, a_prev,j)^2                       (vkhex, not in eq. 15)
    r_clearance = clip(1 - g_min / band, 0, 1)                      (vkhex, not in eq. 15)
    r_balance = lambda while alive, -alpha lambda on the decision that falls (eq. 10)

The env evaluates them once per decision window (env ``decision``; a window of one
100 Hz tick is the paper's MDP): v is the window's mean body velocity, the power its mean
mechanical power, and r_joint, r_rp the window means of their per-tick values
(``vkhex.sim.env``). Deviations of the defaults from eq. 15, each measured in issue 12
(figures in docs/hierarchy.md's deviations table; ``--preset paper`` restores eq. 15):

* ``vel_kernel = "laplace"``, ``vel_sigma = 0.3`` m/s, ``scales.vel = -3`` (paper: gauss,
  k = 1, w1 = -0.1). On the window mean the velocity is clean (per-decision S.D. 3-10 mm/s
  for a fixed gait), so the kernel can have a kink at zero error: its slope there,
  |w1| / s = 10 per m/s, makes precise tracking pay (the energy term, whose slope in speed
  is ~0.3 dP/dv / (m g v_cmd) = 0.3-2.8 per m/s, cannot buy a slower walk). Its width s
  keeps a slope at every error up to the top command: walking at half the command must
  beat stepping in place. Measured with the first default s = 0.1 m/s, w1 = -2: the slope
  at an error e is 20 exp(-e / 0.1), 1.0 per m/s at a standing robot commanded 0.3 and
  0.05 at 0.6, below the energy term's; SAC from scratch (three 40k-decision CPU runs)
  drifted to stepping in place (training speed 0.11 -> 0.02 m/s, vel term -1.67 = what
  standing earns under commands uniform in 0-0.6) and its policies walked 0.04 / 0.005
  m/s at 0.5 / 0.6 m/s commands. With the paper's k = 1 a 15 % error at 0.3 m/s costs
  2e-4 per step.
* ``energy_speed = "capped"`` (paper: the actual speed): the CoT term over
  min(|v|, |v_cmd|), held from below at ``energy_speed_floor``. Divided by the actual speed,
  walking faster than commanded lowers the CoT term (measured on the tripod: -0.3 CoT
  from -1.44 at 0.1 m/s to -0.39 at 0.5), so the paper's optimum overshoots every command.
  Divided by the commanded speed ("command", the default until the eleventh session), the
  term ranks gaits by power at that command, but walking slower than commanded then saves
  power for free: at 0.1-0.2 m/s the reward ranked walking 10-12 % slow first
  (``eval.gait_landscape``: 0.088 m/s at a 0.1 command), because the short-swing gaits
  drift sideways 0.02-0.03 m/s and the 3-D error norm has little slope along the command
  (``eval.velocity_error``). Capped, slower than commanded pays the real CoT and faster
  the power at the command: the optimum at 0.1 m/s moved to 0.094-0.099 m/s
  (``gait_landscape_step_lowspeed_capped.json``).
* ``scales.action_rate = -0.25``: a gait is a persistent choice; without it SAC's learned
  policies changed every entry by +-0.6 between decisions (measured), so the realized
  offsets never settled into any gait.
* ``action_rate_circular = True``: d is a_j - a_prev,j, except on the action's angle
  entries (the phase offsets, ``gait.periodic_entries``), where it is the difference the
  short way round their circle (a = -1 and +1 are one offset), wrapped into [-1, 1). Else
  an offset that moves 0.05 cycle across the seam counts as a change of 1.9, and a policy
  that produces offsets without bounds (agents' ``periodic_entries``) would be charged
  for crossing a seam that is not a change of gait.
* ``scales.clearance = -1``, ``clearance_band = 0.03`` m: r_clearance penalizes the window's
  smallest gap g_min between neighbouring legs' femur / shank segments
  (``terminations.self_clearance``, the quantity whose sign is the self-collision
  termination) linearly below the band. Without it the reward is blind to how close a gait
  runs to that termination, and the optimum at the top command sits beside it: measured
  (tripod pattern, 0.6 m/s, randomized, 4 models, 6 s; docs/learning.md, sixteenth session)
  the gap falls about 1.2 cm per cm of step, 2.2-2.9 cm at the 0.210 m step
  that walks 0.6 m/s at duty 0.5, 0.7-1.7 cm at 0.221 m, about 0 (half the models fall) at
  0.231 m; 3.2-3.8 cm at duty 0.55 and 0.189 m. At 0.5 m/s every tripod gap is 6.6-7.9 cm, at
  0.3 m/s 14 cm, so the band touches only the top of the command range. Every learner fall
  whose cause was logged was a self-collision at 0.55-0.6 m/s (docs/learning.md, fifteenth
  session); a hard step bound (``gait.step_length_max`` 0.21) removed the falls; since the
  seventeenth session the bound is 0.19 m, where no action sequence tried made legs
  touch. Trained with the term (sixteenth session): on one H200 1 of 6 newest
  checkpoints fell against 4 of the same seeds' runs without it; within the CPU presets'
  20k-40k decisions 3 of 6 runs still fell at 0.6 m/s.
* ``fall_alpha = 1``: lambda (auto) now includes the new terms' bounds, and a fall already
  loses every later reward; with alpha = 10 the fall penalty (-55 per fall) dwarfed every
  gait difference (0.1-0.5 per decision) and SAC learned to take short, safe steps at every
  command (measured: 0.06-0.1 m/s at commands up to 0.6 after 18k decisions).
* ``vel_norm = "along"`` and ``vel_sigma_relative = 0.5`` (seventeenth session; "l2" and the
  fixed 0.3 m/s width before, which configs made then keep): the kernel reads the error
  along the command's heading, with a width of half the command (at least 0.05 m/s). The
  walking test's tolerance is relative (15 % of the command) and the learners' speed errors
  were about absolute: a mean |error| of 0.008-0.019 m/s at every command from 0.1 to 0.55
  m/s (18 runs' walking tests, docs/learning.md, seventeenth session), 12 % of the command
  at 0.1 m/s and 2-6 % above it, so 8 of the 18 missed at 0.1 m/s and at most 1 at any
  other speed. With the fixed width a 16 % over-speed at 0.1 m/s cost 0.117 per decision
  (3-D norm: the 0.02-0.03 m/s sideways drift of the short-swing gaits, which the 7-D
  action cannot steer, dilutes the along-command error; 0.159 on the along error alone);
  with the relative width it costs 0.46 and a 25 % over-speed 1.07, and the fixed-gait
  optimum still walks 0.093-0.098 m/s
  (``eval/results/gait_landscape_lowspeed_vel_{l2,along,relative}.json``). Trained (CPU SAC,
  20k decisions, 3 seeds, with the 0.19 m step bound): 2 of 3 walk, the misses only at
  0.1 m/s, in 2 of 9 checkpoints (docs/learning.md, seventeenth session).
  At the top command the width is the old 0.3 m/s, so the slope at a standing robot is
  unchanged there (1.35 per m/s at 0.6, 2.7 at 0.3, 8 at 0.1: all above the 1.0 and 0.05
  that made the first sigma = 0.1 m/s stand, see above).

One option, off by default: ``vel_norm = "l1"`` (the Laplace kernel on |e_along| +
|e_across| + |e_vertical| in the command's frame, so sideways error does not flatten the
along-command slope). On randomized models the drift grows with the step, so it left the
landscape's optimum at 0.1 m/s at 0.088 m/s, and its one 40k-decision CPU SAC run walked
0.015 m/s at 0.1 (docs/learning.md, tenth session). The 3-D norm "l2" (the default until
the seventeenth session) stays available.

Why lambda matters (eq. 10 leaves it open): a fall ends the episode, after which
the return is 0. If a step alive can be worth less than 0, an agent that falls
early out-scores one that walks. Measured with vkhex's first lambda = 1 and the
first time-to-gait preset's tracking weights, a rhythmic tripod that tracks its command
earned -0.91 per step and one stepping in place -1.85, so at gamma = 0.99 living on was
worth about -90 and falling -10; neither PPO nor SAC learned to walk. With the
paper's weights the stepping robot is also below 0 (-0.25 per step: the CoT
term alone is -1.14). ``balance_lambda = None`` (the default, "auto") therefore
sets lambda to the largest penalty one decision can carry (``penalty_bound``), so
that every decision alive earns >= 0 whatever the scales; a number overrides it.

Each term is returned separately so the env can log ``reward/<name>``; the
weights are the config's ``reward.scales`` and the keys of ``TERMS`` must equal
them (a test asserts this).
"""

from __future__ import annotations

from collections.abc import Mapping

import jax
import jax.numpy as jp
import ml_collections

from vkhex.robot import gait

TERMS: tuple[str, ...] = ("balance", "vel", "energy", "joint", "rp", "action_rate", "clearance")
PENALTY_TERMS: tuple[str, ...] = ("vel", "energy", "joint", "rp", "action_rate", "clearance")
VEL_KERNELS: tuple[str, ...] = ("gauss", "laplace")
VEL_NORMS: tuple[str, ...] = ("l2", "l1", "along")
ENERGY_SPEEDS: tuple[str, ...] = ("command", "actual", "capped")


def default_config() -> ml_collections.ConfigDict:
    """The task's reward: paper Table 2's w2, w3, w4, p, q, beta; every other default is a
    deviation named in the module docstring (``paper_overrides`` restores eq. 15)."""
    cfg = ml_collections.ConfigDict()
    cfg.scales = ml_collections.ConfigDict(
        dict(
            balance=1.0,
            vel=-3.0,
            energy=-0.3,
            joint=-0.1,
            rp=-0.35,
            action_rate=-0.25,
            clearance=-1.0,
        )
    )
    # Eq. 10: lambda, alpha are unspecified in the paper. None ("auto"): lambda =
    # penalty_bound(cfg), so a decision alive never earns less than 0 (module docstring);
    # a number (--env.reward.balance_lambda=1.0) fixes it.
    cfg.balance_lambda = None
    cfg.fall_alpha = 1.0
    # Eq. 11's shape (module docstring): "gauss" 1 - exp(-k e^2) with k = vel_k (the
    # paper's k = 1), or "laplace" 1 - exp(-e / vel_sigma), e = ||v_cmd - v|| (m/s).
    cfg.vel_kernel = "laplace"
    cfg.vel_k = 1.0
    cfg.vel_sigma = 0.3
    # The laplace kernel's error norm (module docstring): "l2" ||v_cmd - v||, "along" the
    # error along the command's heading only, or "l1"
    # |e_along| + |e_across| + |e_vertical| in the command's frame.
    # Default "along" (seventeenth session; "l2" before, as configs made then keep).
    cfg.vel_norm = "along"
    # The laplace kernel's width (module docstring): None, the fixed vel_sigma (m/s); a
    # number r, the width r max(|v_cmd|, vel_sigma_floor), so an error of a given fraction
    # of the command costs the same at every commanded speed. Default 0.5: at the top
    # command (0.6 m/s) the width is vel_sigma's 0.3 m/s; at 0.1 m/s it is 0.05 m/s.
    cfg.vel_sigma_relative = 0.5
    cfg.vel_sigma_floor = 0.1
    # Eq. 13 p = q = 1.5 (printed "m, n"), eq. 14 beta = 2 (printed "omega").
    cfg.joint_p = 1.5
    cfg.joint_q = 1.5
    cfg.rp_beta = 2.0
    # Eq. 12's speed: "command" |v_cmd|, "actual" |v| (the paper's) or "capped"
    # min(|v|, |v_cmd|) held from below at energy_speed_floor (module docstring; the
    # default since the eleventh session, "command" before).
    cfg.energy_speed = "capped"
    # "capped" only: the reference speed is never below this (m/s), so slowing below it
    # earns no further energy credit (a standing robot's term stays bounded; cot_clip too).
    cfg.energy_speed_floor = 0.05
    # CoT divides by a speed; below this one the denominator is held (m/s) so a
    # standing robot is not punished without bound (SPEC §3).
    cfg.cot_speed_guard = 0.1
    # r_action_rate on the offset entries: the circular difference (module docstring);
    # False: the plain difference, as runs made before this key were trained.
    cfg.action_rate_circular = True
    # Per-decision cap on the CoT term so one violent step cannot dominate a batch.
    cfg.cot_clip = 10.0
    # r_clearance (module docstring): neighbouring legs' smallest gap in the decision
    # window, penalized linearly below this band (m), 1 at contact (self-collision ends the
    # episode there).
    cfg.clearance_band = 0.03
    return cfg


# Eq. 15 as printed (with SPEC §3's sign reading), on top of default_config().
PAPER_OVERRIDES: tuple[tuple[str, object], ...] = (
    ("scales.vel", -0.1),
    ("scales.action_rate", 0.0),
    ("scales.clearance", 0.0),
    ("vel_kernel", "gauss"),  # with vel_k = 1, the default (eq. 11's k)
    ("energy_speed", "actual"),
    ("fall_alpha", 10.0),
)


def validate(cfg: Mapping) -> None:
    """Raises ValueError on an unknown kernel or energy speed, or scales that are not TERMS."""
    if cfg["vel_kernel"] not in VEL_KERNELS:
        raise ValueError(
            f"reward.vel_kernel must be one of {VEL_KERNELS}, got {cfg['vel_kernel']!r}"
        )
    if cfg["vel_norm"] not in VEL_NORMS:
        raise ValueError(f"reward.vel_norm must be one of {VEL_NORMS}, got {cfg['vel_norm']!r}")
    r = cfg.get("vel_sigma_relative")
    if r is not None and (float(r) <= 0.0 or float(cfg["vel_sigma_floor"]) <= 0.0):
        raise ValueError("reward.vel_sigma_relative and vel_sigma_floor must be > 0")
    if cfg["energy_speed"] not in ENERGY_SPEEDS:
        raise ValueError(
            f"reward.energy_speed must be one of {ENERGY_SPEEDS}, got {cfg['energy_speed']!r}"
        )
    if set(cfg["scales"]) != set(TERMS):
        raise ValueError(f"reward.scales {sorted(cfg['scales'])} != terms {sorted(TERMS)}")


def penalty_bound(cfg: Mapping) -> float:
    """Largest total penalty one decision can carry: sum_k |w_k| max(r_k).

    r_vel, r_rp, r_clearance <= 1, r_joint <= 2, r_energy <= cot_clip (as the env applies
    it), r_action_rate <= 4 (actions in [-1, 1]).
    """
    upper = {"vel": 1.0, "energy": float(cfg["cot_clip"]), "joint": 2.0, "rp": 1.0}
    upper["action_rate"] = 4.0
    upper["clearance"] = 1.0
    return float(sum(abs(cfg["scales"][k]) * upper[k] for k in PENALTY_TERMS))


def balance_lambda(cfg: Mapping) -> float:
    """Eq. 10's lambda: the configured number, or ``penalty_bound`` when None (auto)."""
    if cfg["balance_lambda"] is None:
        return penalty_bound(cfg)
    return float(cfg["balance_lambda"])


def balance(fell: jax.Array, lam: float, alpha: float) -> jax.Array:
    """Eq. 10. fell: [] bool."""
    return jp.where(fell, -alpha * lam, lam)


def velocity(v_cmd: jax.Array, v: jax.Array, cfg: Mapping) -> jax.Array:
    """Eq. 11 as a penalty in [0, 1). v_cmd, v: [3] body frame, m/s; kernel from cfg."""
    if cfg["vel_kernel"] == "gauss":
        return 1.0 - jp.exp(-cfg["vel_k"] * jp.sum(jp.square(v_cmd - v)))
    if cfg["vel_norm"] == "l1":
        err = jp.sum(jp.abs(command_frame(v_cmd - v, v_cmd)))
    elif cfg["vel_norm"] == "along":
        err = jp.abs(command_frame(v_cmd - v, v_cmd)[0])
    else:
        err = jp.sqrt(jp.sum(jp.square(v_cmd - v)) + 1e-12)
    return 1.0 - jp.exp(-err / velocity_width(v_cmd, cfg))


def velocity_width(v_cmd: jax.Array, cfg: Mapping) -> jax.Array | float:
    """[] the laplace kernel's width, m/s: ``vel_sigma``, or with ``vel_sigma_relative`` r
    the width r max(|v_cmd,xy|, vel_sigma_floor)."""
    r = cfg.get("vel_sigma_relative")
    if r is None:
        return cfg["vel_sigma"]
    return float(r) * jp.maximum(gait.planar_speed(v_cmd), cfg["vel_sigma_floor"])


def command_frame(d: jax.Array, v_cmd: jax.Array) -> jax.Array:
    """[3] body-frame vector d as (along the command's planar heading, across it, vertical);
    body +x is the heading when the command is (near) zero."""
    h = gait.heading(v_cmd)
    return jp.stack([d[0] * h[0] + d[1] * h[1], d[1] * h[0] - d[0] * h[1], d[2]])


def cost_of_transport(
    mech_power: jax.Array, mass: jax.Array, speed: jax.Array, gravity: float, guard: float
) -> jax.Array:
    """Eq. 12. mech_power: [] sum_i |tau_i omega_i| in W; speed: [] m/s."""
    return mech_power / (mass * gravity * jp.maximum(speed, guard))


def energy(
    mech_power: jax.Array,
    mass: jax.Array,
    speed: jax.Array,
    command_speed: jax.Array,
    gravity: float,
    cfg: Mapping,
) -> jax.Array:
    """Eq. 12's term: the CoT at the commanded, the actual or the capped speed
    (``energy_speed``), clipped at ``cot_clip``. speed, command_speed: [] planar, m/s."""
    if cfg["energy_speed"] == "capped":
        ref, guard = jp.minimum(speed, command_speed), cfg["energy_speed_floor"]
    else:
        ref = command_speed if cfg["energy_speed"] == "command" else speed
        guard = cfg["cot_speed_guard"]
    cot = cost_of_transport(mech_power, mass, ref, gravity, guard)
    return jp.minimum(cot, cfg["cot_clip"])


def joint_tracking(dq: jax.Array, dqd: jax.Array, p: float, q: float) -> jax.Array:
    """Eq. 13 as a penalty. dq: [18] rad, dqd: [18] rad/s tracking errors."""
    return 2.0 - jp.exp(-p * jp.sum(jp.square(dq))) - jp.exp(-q * jp.sum(jp.square(dqd)))


def roll_pitch(omega_base: jax.Array, beta: float) -> jax.Array:
    """Eq. 14 as a penalty. omega_base: [3] body angular velocity, rad/s."""
    return 1.0 - jp.exp(-beta * jp.sum(jp.square(omega_base)))


def action_rate(
    action: jax.Array, previous: jax.Array, periodic: tuple[int, ...] = ()
) -> jax.Array:
    """Mean squared change of the [7] action since the previous decision, in [0, 4]; on
    the ``periodic`` entries the change the short way round (wrapped into [-1, 1))."""
    d = action - previous
    if periodic:
        idx = jp.asarray(periodic)
        d = d.at[idx].set(jp.mod(d[idx] + 1.0, 2.0) - 1.0)
    return jp.mean(jp.square(d))


def clearance(gap: jax.Array, band: float) -> jax.Array:
    """r_clearance in [0, 1]: 1 - gap / band, clipped. gap: [] m, the smallest neighbouring-leg
    gap of the window (``terminations.self_clearance``); 0 from ``band`` on, 1 at contact."""
    return jp.clip(1.0 - gap / band, 0.0, 1.0)


def total(terms: dict[str, jax.Array], scales: Mapping) -> jax.Array:
    """Eq. 15: the weighted sum of the terms."""
    return sum(scales[name] * terms[name] for name in TERMS)
