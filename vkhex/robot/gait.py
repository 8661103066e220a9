"""Gait planner: per-leg phase clock and gait modulator (paper eqs. 1-2, SPEC §2).

Each leg ``i`` runs a clock ``c_i ∈ [0, 1)`` that is linear in time and advances
at ``1/T`` cycles per second (``T = cycle_time``, config; not in the action).
Leg 1 (RF) is the reference; the target clock of leg ``i`` is
``c_1 + Δφ_i (mod 1)``, so a positive offset puts a leg ahead of leg 1 and it
lifts off ``(1 - Δφ_i) T`` after leg 1 does. The paper's eq. 2,
``φ_i = φ_1 + Δφ_i``, is read with ``Δφ_i`` as a *fraction of the cycle* in
``[0, 1)``; the paper's
``φ ∈ [0, 2)`` is the per-leg swing/support phase derived from the clock and the
leg's duty factor ``P = P_swing = T_sw / T`` (eq. 1)::

    c < P:   swing,   φ = c / P                 ∈ [0, 1)
    c >= P:  support, φ = 1 + (c - P) / (1 - P)  ∈ [1, 2)

Continuity rule. The policy acts at 100 Hz and may change any parameter on any
tick, but no foot target may jump:

1. Each leg latches duty factor, step length and heading at its own lift-off
   (the instant its clock wraps from ~1 to 0). The swing then runs from where
   the support ended to the new touchdown point, so position is continuous.
2. Realized offsets are slewed toward the commanded ones along the shortest
   way round the circle at no more than ``offset_slew_rate`` cycles/s, with
   ``offset_slew_rate < 1/T`` so that no clock ever runs backwards: a leg can
   never cross its lift-off (where the latch happens) or its touchdown
   backwards, and its phase moves continuously. Leg 1's offset is always 0.

With both, the foot speed stays below a bound set by ``step_length_max``, the
step height and the shortest swing (``duty_min * T``); ``tests/test_trajectory.py``
derives it and drives random action sequences against it.

Everything here is for one robot (six legs, broadcast: no per-leg loop or vmap) and runs
on NumPy float64 (the robot, ``vkhex.deploy``) and jax.numpy float32 (the MJX env, jitted)
alike: the namespace comes from the inputs (``vkhex.robot.xp``); vmap over environments.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Mapping
from types import ModuleType
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from vkhex import layout
from vkhex.constants import NUM_LEGS
from vkhex.robot.xp import Array, clip, float_dtype, namespace, set_at

if TYPE_CHECKING:
    import ml_collections

ACTION_SIZE = 1 + (NUM_LEGS - 1) + 1  # duty, offsets of legs 2..6, step length


def default_config() -> ml_collections.ConfigDict:
    """Gait planner config. The paper gives none of these numbers; each is a vkhex choice.

    (ml_collections is imported here, not at the top: the robot runtime takes its config from
    the deploy bundle and never calls this.)
    """
    import ml_collections

    cfg = ml_collections.ConfigDict()
    # Gait cycle T_sw + T_st, s. Not in the paper's action (SPEC §2); the body
    # speed then follows from v = s / T_st. Measured (nominal model, SMC): at
    # T = 0.6 s the wave gait's 0.1 s swings are too fast to track (joint RMSE
    # 0.12 rad) and it walks 16 % slow at 0.1 m/s; at 0.8 s it is within 1 %. But
    # 0.6 m/s (the paper's top speed) needs s = v (1 - P) T below the ~0.236 m at which
    # neighbouring legs touch (self-collision): at T = 0.8 only P >= 0.51 gives that, and
    # the tripod there walked 0.527 m/s at best and self-collided at 0.59-0.6 (issue 12's
    # fixed-gait grid, nominal, 6 s). At T = 0.7 it walks 0.581 m/s at 0.6 without a fall,
    # and every duty down to 0.15 still walks at 0.05-0.1 m/s.
    cfg.cycle_time = 0.7
    # Max rate at which realized phase offsets follow the command, cycles/s. Must
    # stay below 1/cycle_time so clocks never run backwards; 0.5 lets a leg move
    # half a cycle (tripod <-> wave neighbour) in one second while the fastest
    # clock runs at most (1/T + rate) * T = 1.4x nominal.
    cfg.offset_slew_rate = 0.5
    # Duty factor range P_swing that the action [-1, 1] maps onto. Includes the
    # three rhythmic gaits (wave 1/6, quadruped 1/3, tripod 1/2) strictly inside,
    # so a tanh policy can express them without saturating. Below ~0.15 the
    # swing gets too fast for the servos; above 0.55 fewer than three legs are
    # on the ground on average.
    cfg.duty_min = 0.15
    cfg.duty_max = 0.55
    # Step length range, m: the action's last entry maps onto [0, step_length_max].
    # 0.6 m/s (the paper's top training speed) in a tripod at T = 0.7 s needs
    # s = v * T_st = 0.21 m. Past a wall neighbouring legs touch and the self-collision
    # termination ends the run: at 0.6 m/s on randomized models the tripod pattern walks
    # with no fall up to 0.208 m (duty 0.55) / 0.221 m (duty 0.5) and self-collides on
    # 75-100 % of them from 0.217 / 0.231 m (eval/results/gait_landscape_tripod_cliff_steps.json).
    # 0.19 m (the default since the seventeenth session; 0.25 before, which reached past the
    # wall): measured (eval.step_stress, 32 randomized models x 8 s under a new arbitrary
    # duty / offset action every decision at the longest step; eval/results/step_stress*.json)
    # the share of rollouts in which neighbouring legs touch is 100 % at 0.25 m, 31 % at
    # 0.21, 6 % at 0.20 and 0 at 0.19 (smallest gap 1.1 cm); at the top duty (0.55) 12 %,
    # 0, 0 at 0.21 / 0.20 / 0.19. The touching pair is mostly RM-RR, femur on femur, feet
    # down at opposite ends of their steps after short (0.1-0.2 s) swings, RR's foot 3 cm past
    # its planned touchdown (docs/learning.md, seventeenth session). At 0.19 m no
    # action sequence tried reached the termination (a measurement on 32 models, not a
    # proof). What it costs: the planned top speed is 0.19 / ((1 - P) T), 0.54 m/s for the
    # tripod at P = 0.5 and 0.60 at 0.55 (within 15 % of 0.6 m/s needs P >= 0.47), 0.41 for
    # the quadruped and 0.33 m/s for the wave.
    # With 0.21 m no run of a CPU A/B fell (docs/learning.md, fifteenth session).
    cfg.step_length_max = 0.19
    # Where the circle of phase offsets is cut to map onto the action interval: the
    # ends a = -1 and a = +1 both mean this offset (cycles). At 0 (the first
    # mapping), offset 0, which every rhythmic gait uses for some legs, sat at the
    # saturated ends of a tanh policy. 1/12 lies halfway between the multiples of 1/6
    # that the tripod, quadruped and wave use, so each of those is at |a| <= 5/6.
    cfg.offset_seam = 1.0 / 12.0
    # What a zero offset action means. None (the paper): every leg's offset at a = 0
    # is offset_seam + 1/2, the same for all legs (five legs in swing together). A
    # rhythmic gait's name: a = 0 is that gait's offsets and a in [-1, 1] covers the
    # circle around them, offset = that gait's + a / 2 (the seam sits opposite; for
    # "tripod" only the quadruped's LR offset lands on it). A gait prior in the spirit
    # of PMTG (Iscen et al. 2018): the policy starts from a coordinated gait instead
    # of having to find one among 5-D offsets. Off in the paper preset.
    cfg.offset_prior = None
    # Option (issue 12), off by default: what the five offset entries of the action are.
    # "legs" (the paper): the offsets of legs 2..6 relative to leg 1, each on its own.
    # "waves": a metachronal wave (Wilson 1966) and three residuals. Entries 1-2 are the
    # ipsilateral lag psi (each leg lifts off psi of a cycle after the leg behind it on
    # its side) and the contralateral lag chi (LF lifts off chi after RF), each the whole
    # circle like a "legs" offset (seam and centre as there); entries 3-5 add
    # offset_residual * a cycles to RR, LR and LM, so every offset pattern stays
    # reachable. With zero residuals the offsets are RM = psi, RR = 2 psi, LR = 2 psi -
    # chi, LM = psi - chi, LF = -chi: the tripod (psi, chi) = (1/2, 1/2), the quadruped
    # (1/3, 2/3), the wave (1/6, 1/2) and the continuum between them form a 2-D torus on
    # which a zero action is one generic point (psi = chi = seam + 1/2, no rhythmic gait).
    # Why: measured (eval.gait_search, issue 12), local search over the legs' five
    # offsets fixes duty and step and stalls with uncoordinated offsets, 0.3-0.6 per
    # decision below the tripod's return at 0.3-0.5 m/s. Measured in these coordinates,
    # the same search did no better (with residuals of 0.5 or 0.1 cycle), within its
    # selection noise; not yet trained with RL, so not the default.
    #
    # "spaced" (issue 12, the default; the paper preset keeps "legs"): the "waves"
    # coordinates with both lags kept on the arc where neighbouring legs never swing
    # together at the action's own duty P. Each lag entry is a circle (as in "waves", zero
    # action at offset_seam + 1/2) cut at lag 0, where neighbours lift off together, and
    # pressed linearly onto the arc [P, 1 - P] (P taken at most 1/2): lag = P + (1 - 2 P)
    # raw, raw in [0, 1). The three residuals are scaled to half the lags' slack to the
    # arc's ends (and at most offset_residual), so every one of the 7 neighbour pairs stays
    # at least P apart: neighbour_bound(offsets) >= min(P, 1/2) for every action
    # (tests/test_gait.py). Not a target gait: at a short swing nearly every wave is
    # allowed, at P = 1/2 only the tripod is (the one offset pattern with all neighbours
    # half a cycle apart), and the zero action is no rhythmic gait at any duty (at the duty
    # entry's centre, P = 0.35, the arc is only [0.35, 0.65], so it lies 0.025 cycle from
    # the tripod's lags there). Why: measured (eval.spacing_path, fixed gaits, nominal and
    # randomized), with the offsets spaced by the duty the duty entry alone points the
    # paper's way (low duty best at 0.1 m/s, rising to the tripod from 0.3 m/s), where at
    # the learners' unspaced offsets every one-entry move was flat or downhill
    # (eval.gait_path, coordination_path). Unlike that probe's pushes (a fixed-point
    # iteration that stalls where offsets wind round a 4-cycle of neighbours), this mapping
    # meets the bound by construction.
    # Measured (one H100, SAC fast preset, 2048 envs, alone, seeds 0 / 1 / 2, from scratch):
    # first checkpoint walking 0.1-0.6 m/s within 15 % (nominal, 8 s) at 409,600 / 614,400 /
    # 614,400 decisions, 259 / 300 / 297 s compile included, and the duty adapts: 0.152 at
    # 0.1 m/s in every seed, 0.52 / 0.41 / 0.15 at 0.2, 0.54-0.55 from 0.3 m/s; with "legs"
    # every run sat at 0.15-0.23 at every speed (benchmarks/README.md).
    cfg.offset_basis = "spaced"
    cfg.offset_residual = 0.5
    # Option, off by default: support feet move back at the CURRENT command's rate
    # s / T_st instead of the step latched at touchdown (eq. 5's support from +s/2 to
    # -s/2); the same under a constant action. With latching, an action changes the
    # robot's motion only if a leg lifts off during its 10 ms (2.5 % of tripod ticks),
    # which makes RL's credit assignment hard; live, every action changes the body
    # speed at once. Positions stay continuous and support feet are held within
    # step_length_max / 2 of the foothold. Not the default because it is not yet
    # shown to help and it breaks starts: measured, a tripod commanded 0.5 m/s from
    # standstill falls (support feet that touched down with a zero step run out of
    # room), where the latched planner walks off smoothly.
    cfg.live_support_speed = False
    # What a leg latches at lift-off: "instant", the command of that physics step, or
    # "mean", the mean command since the leg's previous lift-off. With "instant" the
    # step and duty a leg walks with depend on the one policy tick that happened to
    # coincide with its lift-off (2.5 % of tripod ticks); with "mean" every tick of
    # the last cycle counts equally, so every action has a (1/N) effect of the same
    # sign on the coming steps. Both keep every foot target continuous. Default "mean"
    # (issue 12; the paper preset keeps "instant", the first mapping): measured on one
    # H100, SAC fast preset, 2048 envs, seed 0 each, alone, the same budget: with "mean"
    # the first checkpoint walking 0.1-0.6 m/s within 15 % came at 614k decisions / 278 s
    # (instant: 819k / 327 s), and its duty rose with speed (0.154 at 0.1 m/s to 0.228 at
    # 0.6, 10-cycle report; instant: 0.154-0.158 at every speed). In eval.switch_value
    # from the instant policy's gait, one decision of the tripod pays at 0.5 / 0.6 m/s
    # with "mean" (+0.67 / +0.25) and loses with "instant" (-0.16 / -0.42).
    cfg.latch = "mean"
    # How the action's last entry becomes a step length. None (the paper): a in
    # [-1, 1] maps onto [0, step_length_max]. A number r (m): a residual on the step
    # that walks at the commanded speed, s = |v_cmd| (1 - P) T + a r, so a = 0 tracks
    # the command by construction and the policy learns the gait and corrections of
    # at most +-r (a PMTG-style feed-forward, Iscen et al. 2018). Why it exists: under
    # the paper's mapping no algorithm learned to map the command onto the step within
    # the budgets measured in issue 4 (only lift-off ticks move the step, see
    # live_support_speed), so the time-to-gait presets use it; the paper preset does not.
    cfg.step_residual = None
    # Option (issue 12): what the action's last entry means. None (the paper): the step
    # length, a in [-1, 1] onto [0, step_length_max]. A number v_max (m/s): the planned
    # body speed, a onto [0, v_max], and the step is the planner's own s = v (1 - P) T for
    # the action's duty P (clipped to [0, step_length_max]). Not tied to the command (the
    # policy still chooses how fast to walk: no prior), it makes duty and speed separate
    # controls. Why: under step lengths, a duty change at a fixed action changes the speed
    # (v = s / ((1 - P) T)), so going from a wave to a tripod at one speed is a coordinated
    # move of two entries. Measured (SAC from scratch, CPU, 40k decisions): duty saturated
    # at duty_min (pre-tanh -2.1 to -2.7, tanh' 0.03) under both mappings; not shown to
    # help yet, so off by default.
    cfg.planned_speed_max = None
    # Option (issue 12), off by default: what the duty entry of the action means. "range"
    # (the paper): a in [-1, 1] maps onto [duty_min, duty_max]. "neighbour": onto
    # [duty_min, P_nb], where P_nb = neighbour_bound(commanded offsets) is the longest
    # swing with which no two neighbouring legs (vkhex.layout.NEIGHBOUR_PAIRS) are in the
    # air together, clipped to [duty_min, duty_max]; a = 1 is then exactly the tripod's,
    # the quadruped's and the wave's own P_swing at their offsets. Why: measured in the
    # fixed-gait landscape (eval/results/gait_landscape.json, randomized, 4 seeds), the
    # return falls with duty for uncoordinated offsets at every speed (random offsets:
    # 5.79 -> 5.03 per decision from P = 0.15 to 0.5 at 0.1 m/s, 5.95 -> 5.48 at 0.3) and
    # rises with it only on coordinated ones (tripod: 5.93 -> 6.55 at 0.3 m/s); SAC from
    # random offsets drove the duty to duty_min within 200k decisions in every GPU run and
    # kept it there, where offset precision is worth nothing. With "neighbour" a duty
    # action's meaning no longer depends on how well the offsets are coordinated.
    cfg.duty_basis = "range"
    # Standing start (vkhex; the paper does not say how a gait starts): every leg stands on
    # its foothold, foot down, until its own first lift-off, where it takes the command and
    # joins the gait. The start is then the same pose whatever the initial phase offsets,
    # so an episode can begin in any gait (env ``initial_gait``) without a jump in any foot
    # target. False: the first mapping, where legs whose clock starts inside the swing
    # begin the episode in the air.
    cfg.standing_start = True
    return cfg


def _optional_float(x: Any) -> float | None:
    return None if x is None else float(x)


def _latch_mean(latch: str) -> bool:
    if latch not in ("instant", "mean"):
        raise ValueError(f"gait.latch must be 'instant' or 'mean', got {latch!r}")
    return latch == "mean"


@dataclasses.dataclass(frozen=True)
class GaitParams:
    """Static gait planner parameters (see ``default_config``).

    cycle_time: T, s. offset_slew_rate: cycles/s, < 1/T. duty_min, duty_max:
    range of P_swing, in (0, 1). step_length_max: m.
    """

    cycle_time: float
    offset_slew_rate: float
    duty_min: float
    duty_max: float
    step_length_max: float
    offset_seam: float = 0.0
    live_support_speed: bool = False
    latch_mean: bool = False
    step_residual: float | None = None
    offset_prior: str | None = None
    standing_start: bool = False
    planned_speed_max: float | None = None
    offset_basis: str = "legs"
    offset_residual: float = 0.5
    duty_basis: str = "range"

    @property
    def offset_center(self) -> tuple[float, ...]:
        """Offsets of legs 2..6 at a zero action, cycles (see ``offset_prior``)."""
        return layout.offset_center(self.offset_seam, self.offset_prior)

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any]) -> GaitParams:
        """cfg: the env config's ``gait`` section (a ConfigDict, or the plain dict of a
        deploy bundle; keys added after the first bundles default to the first mapping).
        Raises ValueError on an unsafe config."""
        params = cls(
            cycle_time=float(cfg["cycle_time"]),
            offset_slew_rate=float(cfg["offset_slew_rate"]),
            duty_min=float(cfg["duty_min"]),
            duty_max=float(cfg["duty_max"]),
            step_length_max=float(cfg["step_length_max"]),
            offset_seam=float(cfg.get("offset_seam", 0.0)),
            live_support_speed=bool(cfg.get("live_support_speed", False)),
            latch_mean=_latch_mean(cfg.get("latch", "instant")),
            step_residual=_optional_float(cfg.get("step_residual", None)),
            offset_prior=cfg.get("offset_prior", None),
            standing_start=bool(cfg.get("standing_start", False)),
            planned_speed_max=_optional_float(cfg.get("planned_speed_max", None)),
            offset_basis=str(cfg.get("offset_basis", "legs")),
            offset_residual=float(cfg.get("offset_residual", 0.5)),
            duty_basis=str(cfg.get("duty_basis", "range")),
        )
        if params.duty_basis not in DUTY_BASES:
            raise ValueError(f"duty_basis must be one of {DUTY_BASES}, got {params.duty_basis!r}")
        if params.offset_basis not in OFFSET_BASES:
            raise ValueError(
                f"offset_basis must be one of {OFFSET_BASES}, got {params.offset_basis!r}"
            )
        if params.offset_basis != "legs" and params.offset_prior is not None:
            raise ValueError(
                "offset_prior applies to the 'legs' offset basis only (gait.offset_basis = 'legs')"
            )
        if params.offset_basis == "spaced" and params.duty_basis != "range":
            raise ValueError(
                "offset_basis 'spaced' keeps neighbours apart itself: duty_basis 'range' "
                "(or gait.offset_basis = 'legs' for the 'neighbour' duty basis)"
            )
        if not 0.0 <= params.offset_residual <= 0.5:
            raise ValueError(
                f"offset_residual must be in [0, 0.5] cycles, got {params.offset_residual}"
            )
        if params.offset_prior not in (None, *RHYTHMIC_GAITS):
            raise ValueError(
                f"offset_prior must be None or one of {sorted(RHYTHMIC_GAITS)}, "
                f"got {params.offset_prior!r}"
            )
        if params.cycle_time <= 0.0:
            raise ValueError(f"cycle_time must be > 0, got {params.cycle_time}")
        if not 0.0 <= params.offset_slew_rate < 1.0 / params.cycle_time:
            raise ValueError(
                "offset_slew_rate must be in [0, 1/cycle_time) so that no leg clock runs "
                f"backwards; got {params.offset_slew_rate} with 1/T = {1.0 / params.cycle_time}"
            )
        if not 0.0 < params.duty_min <= params.duty_max < 1.0:
            raise ValueError(
                f"need 0 < duty_min <= duty_max < 1, got {params.duty_min}, {params.duty_max}"
            )
        if params.step_residual is not None and params.step_residual <= 0.0:
            raise ValueError(f"step_residual must be None or > 0 m, got {params.step_residual}")
        if params.step_length_max < 0.0:
            raise ValueError(f"step_length_max must be >= 0, got {params.step_length_max}")
        if params.planned_speed_max is not None:
            if params.planned_speed_max <= 0.0:
                raise ValueError(
                    f"planned_speed_max must be None or > 0 m/s, got {params.planned_speed_max}"
                )
            if params.step_residual is not None:
                raise ValueError("step_residual and planned_speed_max are exclusive")
        return params

    @property
    def clock_rate_max(self) -> float:
        """Fastest any leg clock can run, cycles/s (nominal rate plus offset slew)."""
        return 1.0 / self.cycle_time + self.offset_slew_rate


class GaitCommand(NamedTuple):
    """What the gait planner is asked for, for one robot.

    duty: [] P_swing = T_sw / T (clipped to [duty_min, duty_max] when latched).
    offsets: [NUM_LEGS - 1] phase offsets of legs 2..6 relative to leg 1, cycles, [0, 1).
    step_length: [] s, m (clipped to [0, step_length_max] when latched).
    heading: [2] body-frame xy direction of the commanded velocity, |heading| <= 1
        (a unit vector; a longer one is scaled down to unit length).
    """

    duty: Array
    offsets: Array
    step_length: Array
    heading: Array


class GaitState(NamedTuple):
    """Gait planner state for one robot; per-leg arrays in ``constants.LEGS`` order.

    clock: [NUM_LEGS] c_i ∈ [0, 1), cycles.
    offsets: [NUM_LEGS] realized offsets c_i - c_1 (mod 1), cycles; offsets[0] = 0.
    duty: [NUM_LEGS] latched P_swing.
    touchdown: [NUM_LEGS, 2] latched touchdown xy offset from the nominal foothold,
        body frame, m (= step_length * heading / 2), where the current or next
        support starts.
    liftoff: [NUM_LEGS, 2] xy offset where the current swing started, m.
    support: [NUM_LEGS, 2] xy offset of the foot in support, m (meaningful in
        support): it starts at touchdown and moves back at support_velocity.
    support_velocity: [NUM_LEGS, 2] body-frame xy velocity of a support foot, m/s:
        -2 touchdown / T_st of the current command (``live_support_speed``) or of
        the latched one (then the support runs from +touchdown to -touchdown).
    command_sum: [NUM_LEGS, 4] (duty, touchdown xy, count) summed over the physics
        steps since the leg's last lift-off (``latch = "mean"``).
    started: [NUM_LEGS] bool, False while the leg still holds the standing start (its
        foot at the foothold, in support) before its first lift-off.
    """

    clock: Array
    offsets: Array
    duty: Array
    touchdown: Array
    liftoff: Array
    support: Array
    support_velocity: Array
    command_sum: Array
    started: Array

    def replace(self, **fields: Array) -> GaitState:
        return self._replace(**fields)


# The table is declared once, in pure Python (vkhex/layout.py).
RHYTHMIC_GAITS = layout.RHYTHMIC_GAITS


def wrap01(x: Array) -> Array:
    """x mod 1 into [0, 1), guarding the float case where x - floor(x) rounds to 1."""
    return _wrap01(x, namespace(x))


def _wrap01(x: Array, xp: ModuleType) -> Array:
    r = x - xp.floor(x)
    return xp.where(r >= 1.0, r - 1.0, r)


def _wrap_half(x: Array, xp: ModuleType) -> Array:
    """x mod 1 into [-1/2, 1/2): the signed shortest way round the circle, cycles."""
    return x - xp.floor(x + 0.5)


def _full_offsets(cmd: GaitCommand, xp: ModuleType) -> Array:
    """[NUM_LEGS] commanded offsets with leg 1's fixed 0, wrapped into [0, 1)."""
    return _full_offsets_of(xp.asarray(cmd.offsets), xp)


def _full_offsets_of(offsets: Array, xp: ModuleType) -> Array:
    return xp.concatenate([xp.zeros((1,), offsets.dtype), _wrap01(offsets, xp)])


def _touchdown(cmd: GaitCommand, params: GaitParams, xp: ModuleType) -> Array:
    """[2] touchdown xy offset, m, from a command, clipped to the configured ranges."""
    s = clip(cmd.step_length, 0.0, params.step_length_max, xp)
    heading = xp.asarray(cmd.heading)
    # Scaling down (never up) keeps |touchdown| <= step_length_max / 2 without a
    # division by zero for a zero heading.
    heading = heading / xp.maximum(1.0, xp.linalg.norm(heading))
    return 0.5 * s * heading


def _duty(cmd: GaitCommand, params: GaitParams, xp: ModuleType) -> Array:
    return clip(cmd.duty, params.duty_min, params.duty_max, xp)


def _command_namespace(cmd: GaitCommand) -> ModuleType:
    return namespace(cmd.duty, cmd.offsets, cmd.step_length, cmd.heading)


def init_state(cmd: GaitCommand, params: GaitParams) -> GaitState:
    """The robot standing: clocks at the command's offsets, all latched steps zero.

    With ``params.standing_start`` every leg holds its foothold until its first lift-off;
    otherwise legs whose clock starts in the swing swing in place. Either way each leg
    takes the command at its first lift-off.
    Args: cmd, one robot's command. Returns GaitState (shapes in its docstring).
    """
    xp = _command_namespace(cmd)
    offsets = _full_offsets(cmd, xp)
    zeros = xp.zeros((NUM_LEGS, 2), offsets.dtype)
    return GaitState(
        clock=offsets,
        offsets=offsets,
        duty=xp.full((NUM_LEGS,), _duty(cmd, params, xp), offsets.dtype),
        touchdown=zeros,
        liftoff=zeros,
        support=zeros,
        support_velocity=zeros,
        command_sum=xp.zeros((NUM_LEGS, 4)),
        started=xp.full((NUM_LEGS,), not params.standing_start),
    )


def rephase(state: GaitState, offsets: Array) -> GaitState:
    """A standing start moved to other phase offsets [NUM_LEGS - 1] (cycles, legs 2..6):
    clocks and realized offsets jump there, leg 1's clock stays. Only for a state in
    which no leg has started (``started`` all False), where no foot target depends on the
    clocks, so the jump moves no foot; other states are returned unchanged."""
    xp = namespace(state.clock, offsets)
    full = xp.concatenate([xp.zeros((1,), state.offsets.dtype), _wrap01(xp.asarray(offsets), xp)])
    full = xp.asarray(full, state.offsets.dtype)
    standing = ~xp.any(state.started)
    return state.replace(
        clock=xp.where(standing, _wrap01(state.clock[0] + full, xp), state.clock),
        offsets=xp.where(standing, full, state.offsets),
    )


def _support_velocity(touchdown: Array, duty: Array, params: GaitParams) -> Array:
    """[NUM_LEGS, 2] m/s: a support from +touchdown to -touchdown in T_st = (1 - P) T."""
    return -2.0 * touchdown / ((1.0 - duty)[:, None] * params.cycle_time)


def _hold_in_reach(xy: Array, params: GaitParams, xp: ModuleType) -> Array:
    """Scales [NUM_LEGS, 2] offsets down to |xy| <= step_length_max / 2."""
    reach = 0.5 * params.step_length_max
    norm = xp.linalg.norm(xy, axis=-1, keepdims=True)
    return xy * xp.minimum(1.0, reach / xp.maximum(norm, 1e-12))


def step(state: GaitState, cmd: GaitCommand, params: GaitParams, dt: float) -> GaitState:
    """Advances the gait planner by dt seconds (pure).

    Requires dt * params.clock_rate_max < 1 (the clock moves less than a cycle per
    call); at the physics rate it is ~0.005.
    Args: state, cmd for one robot; dt in s. Returns the next GaitState.
    """
    xp = namespace(state.clock, *cmd)
    ref = _wrap01(state.clock[0] + dt / params.cycle_time, xp)
    max_slew = params.offset_slew_rate * dt
    slew = clip(_wrap_half(_full_offsets(cmd, xp) - state.offsets, xp), -max_slew, max_slew, xp)
    offsets = set_at(_wrap01(state.offsets + slew, xp), 0, 0.0)
    clock = _wrap01(ref + offsets, xp)
    # Every clock moves forward by at least dt * (1/T - slew rate) > 0 and by less
    # than a cycle, so a decrease is exactly a wrap, i.e. this leg's lift-off.
    lift = clock < state.clock
    # Clock advance in cycles (a wrap is a lift-off), and the support's time base:
    # the support moves as the leg's clock does, so under a constant command it is
    # exactly eq. 5's +touchdown -> -touchdown over c in [P, 1).
    advance = xp.where(lift, clock + 1.0 - state.clock, clock - state.clock)
    new_td = xp.broadcast_to(_touchdown(cmd, params, xp)[None, :], state.touchdown.shape)
    new_duty = xp.full(state.duty.shape, _duty(cmd, params, xp))
    this = xp.concatenate([new_duty[:, None], new_td, xp.ones_like(new_duty)[:, None]], axis=-1)
    summed = state.command_sum + this
    if params.latch_mean:  # the mean since the last lift-off, this step included
        latch_duty = summed[:, 0] / summed[:, 3]
        latch_td = summed[:, 1:3] / summed[:, 3:4]
    else:
        latch_duty, latch_td = new_duty, new_td
    # Lift-off: the swing starts where the support foot is at the end of its support.
    end_of_support = (
        state.support + state.support_velocity * ((1.0 - state.clock) * params.cycle_time)[:, None]
    )
    liftoff = xp.where(lift[:, None], _hold_in_reach(end_of_support, params, xp), state.liftoff)
    touchdown = xp.where(lift[:, None], latch_td, state.touchdown)
    duty = xp.where(lift, latch_duty, state.duty)
    rate_source = new_td if params.live_support_speed else touchdown
    support_velocity = _support_velocity(rate_source, duty, params)
    # Touch-down (clock crosses P): the support starts at the touchdown point and has
    # moved for the part of the step after the crossing.
    touch = (state.clock < state.duty) & (clock >= duty) & ~lift
    moved = state.support + support_velocity * (advance * params.cycle_time)[:, None]
    landed = touchdown + support_velocity * ((clock - duty) * params.cycle_time)[:, None]
    support = xp.where(touch[:, None], landed, moved)
    support = xp.where((clock >= duty)[:, None], _hold_in_reach(support, params, xp), state.support)
    return GaitState(
        clock=clock,
        offsets=offsets,
        duty=duty,
        touchdown=touchdown,
        liftoff=liftoff,
        support=support,
        support_velocity=support_velocity,
        command_sum=xp.where(lift[:, None], 0.0, summed),
        started=state.started | lift,
    )


def duty_factor(state: GaitState) -> Array:
    """[NUM_LEGS] latched P_swing of each leg."""
    return state.duty


def in_swing(state: GaitState) -> Array:
    """[NUM_LEGS] bool, True where the leg is in swing (c < P, once started)."""
    return (state.clock < state.duty) & state.started


def in_support(state: GaitState) -> Array:
    """[NUM_LEGS] bool, True where the leg is in support (c >= P)."""
    return ~in_swing(state)


@functools.cache
def _below_one(dtype: Any) -> float:
    """The largest value under 1 of a float dtype (exact in that dtype)."""
    return float(np.nextafter(np.ones((), dtype), np.zeros((), dtype)))


def leg_tau(state: GaitState) -> Array:
    """[NUM_LEGS] progress τ ∈ [0, 1) within the current swing or support. A leg that still
    holds the standing start is in support for its whole first cycle, τ = c."""
    xp = namespace(state.clock)
    c, p = state.clock, state.duty
    tau = xp.where(c < p, c / p, (c - p) / (1.0 - p))
    tau = xp.where(state.started, tau, c)
    return clip(tau, 0.0, _below_one(tau.dtype), xp)


def leg_phase(state: GaitState) -> Array:
    """[NUM_LEGS] paper phase φ ∈ [0, 2): [0, 1) swing, [1, 2) support."""
    return namespace(state.clock).where(in_swing(state), 0.0, 1.0) + leg_tau(state)


def leg_phase_rate(state: GaitState, params: GaitParams) -> Array:
    """[NUM_LEGS] dφ/dt, 1/s, at the nominal clock rate 1/T.

    Offset slewing changes a clock's rate by at most ±offset_slew_rate, which this
    ignores (it is meant as a feed-forward term).
    """
    xp = namespace(state.clock)
    return (1.0 / params.cycle_time) / xp.where(in_swing(state), state.duty, 1.0 - state.duty)


def feedforward_step(speed: Array | float, duty: Array | float, params: GaitParams) -> Array:
    """[] m: the step that walks at ``speed`` m/s with duty P_swing, s = v (1 - P) T."""
    return speed * (1.0 - duty) * params.cycle_time


OFFSET_BASES = ("legs", "waves", "spaced")
DUTY_BASES = ("range", "neighbour")


def neighbour_bound(offsets: Array) -> Array:
    """[] the longest P_swing with which no two neighbouring legs swing at once, cycles in
    [0, 1/2]: the smallest circular distance between the phase offsets of a pair in
    ``vkhex.layout.NEIGHBOUR_PAIRS``. offsets: [NUM_LEGS - 1] of legs 2..6, cycles."""
    xp = namespace(offsets)
    full = _full_offsets_of(xp.asarray(offsets), xp)
    d = _wrap01(full[_NEIGHBOUR_I] - full[_NEIGHBOUR_J], xp)
    return xp.min(xp.minimum(d, 1.0 - d))


_NEIGHBOUR_I, _NEIGHBOUR_J = np.asarray(layout.NEIGHBOUR_PAIRS).T


def _duty_high(offsets: Array, params: GaitParams, xp: ModuleType) -> Array | float:
    """[] the duty at a = +1: duty_max, or with ``duty_basis`` "neighbour" the neighbour
    bound of the offsets clipped to [duty_min, duty_max]."""
    if params.duty_basis == "range":
        return params.duty_max
    return clip(neighbour_bound(offsets), params.duty_min, params.duty_max, xp)


def periodic_entries(params: GaitParams) -> tuple[int, ...]:
    """Indices of the action entries that are angles: a = -1 and a = +1 mean the same
    command, so the action's interval is a circle there (``action_to_command``). Every
    offset entry of the "legs" basis; in "waves" the two lags, and the residuals only at
    ``offset_residual`` = 1/2 (a residual of +-1/2 cycle is one offset). A policy may then
    produce those entries without bounds (vkhex.learn.agents.networks' periodic squash)."""
    lags = tuple(range(1, NUM_LEGS))
    if params.offset_basis == "legs" or (
        params.offset_basis == "waves" and params.offset_residual == 0.5
    ):
        return lags
    return lags[:2]  # "spaced": its residuals are bounded by the lags' slack


def _wave_offsets(psi: Array, chi: Array, xp: ModuleType) -> Array:
    """[5] offsets of legs 2..6 (RM, RR, LR, LM, LF) of the metachronal wave (psi, chi)."""
    return xp.stack([psi, 2.0 * psi, 2.0 * psi - chi, psi - chi, -chi])


# "spaced": the arc's position of a lag is kept this far below 1 by the inverse, so that a
# lag at the arc's upper end (1 - P, where the quadruped's chi sits at its own duty) maps
# back to an action on the same side of the cut (float32-safe).
_ARC_TOP = 1.0 - 1e-5


def _spacing(duty: Array, xp: ModuleType) -> tuple[Array, Array]:
    """ "spaced": the lags' arc [P, 1 - P] at duty P (P at most 1/2), as (P, 1 - 2 P)."""
    p = xp.minimum(duty, 0.5)
    return p, 1.0 - 2.0 * p


def _spaced_residual_scale(raw: Array, width: Array, params: GaitParams, xp: ModuleType) -> Array:
    """[] cycles per unit residual entry: half the lags' least slack to the arc's ends, at
    most offset_residual. raw: [2] the lags' arc positions in [0, 1)."""
    slack = width * xp.min(xp.minimum(raw, 1.0 - raw))
    return xp.minimum(params.offset_residual, 0.5 * slack)


def _offsets_of_action(a: Array, duty: Array, params: GaitParams, xp: ModuleType) -> Array:
    """[5] offsets of legs 2..6, cycles in [0, 1), from the action's offset entries [5] and
    the command's duty (read by the "spaced" basis only)."""
    circle = xp.asarray(params.offset_center) + 0.5 * a  # the "legs" mapping, per entry
    if params.offset_basis == "legs":
        return wrap01(circle)
    if params.offset_basis == "waves":
        lags = circle[:2]
        residual = params.offset_residual * a[2:]
    else:  # "spaced"
        low, width = _spacing(duty, xp)
        raw = wrap01(circle[:2])
        lags = low + width * raw
        residual = _spaced_residual_scale(raw, width, params, xp) * a[2:]
    base = _wave_offsets(lags[0], lags[1], xp)
    return wrap01(base + _scatter_residual(residual, xp))


def _scatter_residual(residual: Array, xp: ModuleType) -> Array:
    """[5] offsets of legs 2..6 (RM, RR, LR, LM, LF) with the three residuals on RR, LR,
    LM and zeros on RM and LF (which psi and chi alone set)."""
    z = xp.zeros_like(residual[:1])
    return xp.concatenate([z, residual, z])


def _action_of_offsets(offsets: Array, duty: Array, params: GaitParams, xp: ModuleType) -> Array:
    """Inverse of _offsets_of_action: [5] offset entries in [0, 1) (as ``u``, the action
    mapped to [0, 1]) from the offsets of legs 2..6 and the duty. With "spaced", offsets
    off the duty's arc map to the nearest end of it."""
    center = xp.asarray(params.offset_center)
    if params.offset_basis == "legs":
        return wrap01(offsets - center + 0.5)
    psi, chi = offsets[0], -offsets[4]
    residual = wrap01(offsets - _wave_offsets(psi, chi, xp) + 0.5) - 0.5  # [-1/2, 1/2)
    circle = xp.stack([psi, chi])  # the lags' circle positions ("waves": the lags)
    if params.offset_basis == "waves":
        scale = max(params.offset_residual, 1e-12)
    else:  # "spaced": from the lags on the duty's arc back to their circle positions
        low, width = _spacing(duty, xp)
        open_arc = width > 1e-9  # at P = 1/2 only the tripod's lags exist: any raw
        raw = xp.where(open_arc, (wrap01(circle) - low) / xp.maximum(width, 1e-9), 0.5)
        circle = clip(raw, 0.0, _ARC_TOP, xp)
        scale = _spaced_residual_scale(circle, width, params, xp)
    # Where the scale vanishes (a lag at an end of its arc) no residual is expressible: 0.
    r = residual[1:4] / xp.maximum(scale, 1e-9)
    r = xp.where(scale > 1e-9, clip(r, -1.0, 1.0, xp), 0.0)
    return xp.concatenate([wrap01(circle - center[:2] + 0.5), 0.5 * (r + 1.0)])


def action_to_command(
    action: Array, heading: Array, params: GaitParams, speed: Array | float = 0.0
) -> GaitCommand:
    """Maps a policy action to a command.

    action: [ACTION_SIZE] in [-1, 1] (clipped): duty, offsets of legs 2..6, step length.
    heading: [2] body-frame unit xy direction of the commanded velocity.
    speed: [] commanded planar speed |v_cmd|, m/s; read only with ``step_residual``.
    Duty maps linearly onto [duty_min, duty_max] (with ``duty_basis`` "neighbour" onto
    [duty_min, the offsets' neighbour bound]), offsets to wrap(center + a / 2)
    (center = offset_seam + 1/2, so a = -1 and a = 1 both give offset_seam, or the
    ``offset_prior`` gait's; ``offset_basis`` "waves" and "spaced" as in default_config),
    step length onto [0, step_length_max] m, or with
    ``step_residual`` r to feedforward_step + a r, or with ``planned_speed_max`` v_max
    to the step of a planned speed in [0, v_max] (clipped to step_length_max).
    """
    xp = namespace(action, heading, speed)
    a = clip(xp.asarray(action), -1.0, 1.0, xp)
    u = 0.5 * (a + 1.0)
    if params.duty_basis == "range":
        duty = params.duty_min + u[0] * (params.duty_max - params.duty_min)
        offsets = _offsets_of_action(a[1:NUM_LEGS], duty, params, xp)
    else:  # "neighbour": the duty's top is the offsets' neighbour bound
        offsets = _offsets_of_action(a[1:NUM_LEGS], None, params, xp)
        duty = params.duty_min + u[0] * (_duty_high(offsets, params, xp) - params.duty_min)
    if params.planned_speed_max is not None:
        planned = feedforward_step(u[NUM_LEGS] * params.planned_speed_max, duty, params)
        step_length = xp.minimum(planned, params.step_length_max)
    elif params.step_residual is None:
        step_length = u[NUM_LEGS] * params.step_length_max
    else:
        step_length = feedforward_step(speed, duty, params) + a[NUM_LEGS] * params.step_residual
    return GaitCommand(
        duty=duty,
        offsets=offsets,
        step_length=step_length,
        heading=xp.asarray(heading),
    )


def command_to_action(cmd: GaitCommand, params: GaitParams, speed: Array | float = 0.0) -> Array:
    """Inverse of ``action_to_command``: [ACTION_SIZE] action in [-1, 1] (offsets in [-1, 1)).

    A command outside the configured ranges is clipped to them; speed as there.
    """
    xp = namespace(*cmd, speed)
    duty_span = xp.maximum(_duty_high(xp.asarray(cmd.offsets), params, xp) - params.duty_min, 1e-12)
    duty_clipped = clip(cmd.duty, params.duty_min, params.duty_max, xp)
    duty = clip((duty_clipped - params.duty_min) / duty_span, 0.0, 1.0, xp)
    step = clip(cmd.step_length, 0.0, params.step_length_max, xp)
    if params.planned_speed_max is not None:
        planned = step / ((1.0 - duty_clipped) * params.cycle_time)
        length = clip(planned / params.planned_speed_max, 0.0, 1.0, xp)
    elif params.step_residual is None:
        length = step / max(params.step_length_max, 1e-12)
    else:
        residual = (step - feedforward_step(speed, duty_clipped, params)) / params.step_residual
        length = 0.5 * (clip(residual, -1.0, 1.0, xp) + 1.0)
    u = xp.concatenate(
        [
            xp.atleast_1d(duty),
            _action_of_offsets(xp.asarray(cmd.offsets), duty_clipped, params, xp),
            xp.atleast_1d(length),
        ]
    )
    return 2.0 * u - 1.0


def rhythmic_command(name: str, step_length: Array | float, heading: Array) -> GaitCommand:
    """The fixed command of a rhythmic gait in ``RHYTHMIC_GAITS`` (tripod, quadruped, wave).

    step_length: m. heading: [2] body-frame unit xy direction; its backend (NumPy or JAX)
    is the command's, in the backend's default float.
    """
    xp = namespace(step_length, heading)
    dtype = float_dtype(xp)
    duty, offsets = RHYTHMIC_GAITS[name]
    return GaitCommand(
        duty=xp.asarray(duty, dtype),
        offsets=xp.asarray(offsets, dtype),
        step_length=xp.asarray(step_length, dtype),
        heading=xp.asarray(heading, dtype),
    )


def rhythmic_action(name: str, speed: float, params: GaitParams, xp: ModuleType) -> Array:
    """[ACTION_SIZE] fixed action of a rhythmic gait walking at ``speed`` m/s along +x.

    The planner's speed is v = s / T_st with T_st = (1 - P_swing) T (SPEC §2), so the
    step length is s = v (1 - P_swing) T; with ``step_residual`` the action is the
    residual on that step, so the command must then be ``speed``. Raises ValueError
    when the step would exceed step_length_max.
    """
    duty, _ = RHYTHMIC_GAITS[name]
    step_length = feedforward_step(speed, duty, params)
    if step_length > params.step_length_max + 1e-9:
        raise ValueError(
            f"{name} at {speed} m/s needs a {step_length:.3f} m step, over "
            f"step_length_max {params.step_length_max} m"
        )
    cmd = rhythmic_command(name, step_length, xp.asarray([1.0, 0.0]))
    return command_to_action(cmd, params, speed)


def heading(velocity: Array) -> Array:
    """[2] unit xy direction of a body-frame velocity [3] m/s; +x below 1e-6 m/s."""
    xp = namespace(velocity)
    v = velocity[:2]
    n = xp.linalg.norm(v)
    return xp.where(n > 1e-6, v / xp.maximum(n, 1e-6), xp.asarray([1.0, 0.0]))


def planar_speed(velocity: Array) -> Array:
    """[] |v_xy| of a body-frame velocity [3], m/s (the input of ``step_residual``)."""
    return namespace(velocity).linalg.norm(velocity[:2])
