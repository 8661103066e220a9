"""The observation and action layouts and the rhythmic-gait table, declared once.

Pure Python (no JAX, no NumPy) so that the env, the exporter and the NumPy deploy
runtime share exactly these tuples (``vkhex.robot.observation`` builds the observation from
them). Paper §3.2-3.3.
"""

from __future__ import annotations

from collections.abc import Mapping

# Paper §3.3: the 17-D observation, only what the robot can measure. Units:
# base_linvel m/s and base_angvel rad/s in the body frame (x forward, y left,
# z up), base_height m above the ground, last_action the previous policy output
# in [-1, 1], target_vel the commanded body-frame velocity in m/s.
OBS_LAYOUT: tuple[tuple[str, int], ...] = (
    ("base_linvel", 3),
    ("base_angvel", 3),
    ("base_height", 1),
    ("last_action", 7),
    ("target_vel", 3),
)

# What the planner holds and the paper's observation hides (vkhex addition, config
# ``obs.planner_state``): each leg's clock (sin, cos of 2 pi c_i; [sin x6, cos x6]), its
# latched duty factor P_swing, its latched touchdown xy offset from the foothold (body
# frame, m; the step it is walking, [x, y] per leg) and whether it has left the standing
# start (1) or not (0), in vkhex.constants.LEGS order. The robot computes all of it on
# board, so the policy may read it. Why (issue 12): duty and step latch at each leg's
# lift-off, so the reward of a decision depends on what earlier decisions latched; without
# this the policy's state is not Markov.
PLANNER_LAYOUT: tuple[tuple[str, int], ...] = (
    ("gait_clock", 12),
    ("gait_duty", 6),
    ("gait_touchdown", 12),
    ("gait_started", 6),
)

# Paper §3.2: the 7-D action, each component in [-1, 1] and mapped by
# vkhex.robot.gait.action_to_command onto its physical range from config. The five
# "phase_offsets" entries are the legs' offsets themselves under gait.offset_basis "legs"
# (the paper preset), and two lags and three residuals under "waves" and "spaced" (the
# default: the lags kept on the arc of the action's own duty).
ACTION_LAYOUT: tuple[tuple[str, int], ...] = (
    ("duty_factor", 1),
    ("phase_offsets", 5),
    ("step_length", 1),
)

# The rhythmic gaits as fixed parameters of the gait planner (vkhex.robot.gait, which the
# env and the deploy runtime share).
RHYTHMIC_GAITS: Mapping[str, tuple[float, tuple[float, ...]]] = {
    # name -> (P_swing, offsets Δφ of legs 2..6 = RM, RR, LR, LM, LF, cycles).
    # With eq. 2 (c_i = c_1 + Δφ_i) an offset puts a leg *ahead* of leg 1, so a
    # leg with offset Δφ lifts off (1 - Δφ) T after leg 1; the lift-off times
    # are given in the comments.
    # Tripod: {RF, RR, LM} lift off at 0, {RM, LR, LF} half a cycle later.
    "tripod": (1 / 2, (1 / 2, 0.0, 1 / 2, 0.0, 1 / 2)),
    # Tetrapod: pairs {RF, LR} lift off at 0, {RR, LM} at 1/3, {RM, LF} at 2/3:
    # a back-to-front wave on each side; no two neighbouring legs swing together.
    "quadruped": (1 / 3, (1 / 3, 2 / 3, 0.0, 2 / 3, 1 / 3)),
    # Wave: one leg at a time, back to front on each side; lift-off at
    # RF 0, LR 1/6, LM 2/6, LF 3/6, RR 4/6, RM 5/6.
    "wave": (1 / 6, (1 / 6, 2 / 6, 5 / 6, 4 / 6, 3 / 6)),
}


# Pairs of neighbouring legs (indices into vkhex.constants.LEGS = RF, RM, RR, LR, LM, LF):
# the four ipsilateral neighbours and the three contralateral pairs. Two legs whose phase
# offsets are d cycles apart (the short way round) swing at once unless P_swing <= d, so
# the longest swing with no two neighbours in the air together is the smallest such d
# over these pairs (vkhex.robot.gait.neighbour_bound): 1/2 for the tripod, 1/3 for the
# quadruped and 1/6 for the wave, each gait's own P_swing.
NEIGHBOUR_PAIRS: tuple[tuple[int, int], ...] = (
    (0, 1), (1, 2), (5, 4), (4, 3),  # RF-RM, RM-RR, LF-LM, LM-LR
    (0, 5), (1, 4), (2, 3),  # RF-LF, RM-LM, RR-LR
)  # fmt: skip


def offset_center(seam: float, prior: str | None) -> tuple[float, ...]:
    """Offsets of legs 2..6 at a zero offset action, cycles (``gait.offset_prior``):
    seam + 1/2 for every leg (the paper's mapping), or the prior gait's offsets."""
    if prior is None:
        return (seam + 0.5,) * dict(ACTION_LAYOUT)["phase_offsets"]
    return tuple(float(o) for o in RHYTHMIC_GAITS[prior][1])


OBS_SIZE = sum(n for _, n in OBS_LAYOUT)
ACTION_SIZE = sum(n for _, n in ACTION_LAYOUT)


def slices(layout: tuple[tuple[str, int], ...]) -> dict[str, slice]:
    """Name -> slice into the flat vector."""
    out, start = {}, 0
    for name, size in layout:
        out[name] = slice(start, start + size)
        start += size
    return out


def obs_layout(planner_state: bool) -> tuple[tuple[str, int], ...]:
    """The policy's observation layout: the paper's 17-D ``OBS_LAYOUT``, followed by
    ``PLANNER_LAYOUT`` when ``planner_state``."""
    return OBS_LAYOUT + (PLANNER_LAYOUT if planner_state else ())


def obs_layout_for(env_config: Mapping) -> tuple[tuple[str, int], ...]:
    """The observation layout of an env config (a ConfigDict or a run's JSON dict; runs
    made before ``obs.planner_state`` existed observe the 17-D layout)."""
    obs = env_config.get("obs") or {}
    return obs_layout(bool(obs.get("planner_state", False)))


def size(layout: tuple[tuple[str, int], ...]) -> int:
    """Total length of a layout's flat vector."""
    return sum(n for _, n in layout)
