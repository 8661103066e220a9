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

# Paper §3.2: the 7-D action, each component in [-1, 1] and mapped by
# vkhex.robot.gait.action_to_command onto its physical range from config.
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
