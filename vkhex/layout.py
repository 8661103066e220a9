"""The observation and action layouts, declared once.

Pure Python (no JAX, no NumPy) so that the env, the exporter and the NumPy deploy
runtime share exactly these tuples. Paper §3.2-3.3.
"""

from __future__ import annotations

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
# vkhex.gait.action_to_command onto its physical range from config.
ACTION_LAYOUT: tuple[tuple[str, int], ...] = (
    ("duty_factor", 1),
    ("phase_offsets", 5),
    ("step_length", 1),
)

OBS_SIZE = sum(n for _, n in OBS_LAYOUT)
ACTION_SIZE = sum(n for _, n in ACTION_LAYOUT)


def slices(layout: tuple[tuple[str, int], ...]) -> dict[str, slice]:
    """Name -> slice into the flat vector."""
    out, start = {}, 0
    for name, size in layout:
        out[name] = slice(start, start + size)
        start += size
    return out
