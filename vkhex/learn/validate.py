"""Checks of command-line values and config keys, before anything compiles or writes.

Every failure is a ``UsageError`` whose message is one line naming the flag, what was
expected and what was given (with a did-you-mean for an unknown key); the trainers print
it as ``python -m train.<algo>: error: <message>`` and exit with status 2. Pure Python: no
JAX import, so a bad flag fails in well under a second.
"""

from __future__ import annotations

import dataclasses
import difflib
import types
import typing
from collections.abc import Iterable, Mapping, Sequence
from typing import Any


class UsageError(ValueError):
    """A bad flag, config key or run directory (one-line message; exit status 2)."""


# Ranges of the agent config fields, by name (OffPolicyConfig and PPOConfig share names).
AT_LEAST_1 = frozenset(
    {
        "num_envs",
        "num_timesteps",
        "episode_length",
        "action_repeat",
        "batch_size",
        "buffer_size",
        "grad_updates_per_step",
        "num_critics",
        "policy_delay",
        "eval_every",
        "unroll_length",
        "num_minibatches",
        "num_updates_per_batch",
        "num_evals",
    }
)
AT_LEAST_0 = frozenset({"learning_starts", "num_eval_envs", "seed"})
POSITIVE = frozenset(
    {
        "actor_learning_rate",
        "critic_learning_rate",
        "alpha_learning_rate",
        "learning_rate",
        "init_alpha",
        "reward_scale",
        "reward_scaling",
        "actor_init_scale",
        "desired_kl",
    }
)
NON_NEGATIVE = frozenset(
    {
        "alpha",
        "entropy_cost",
        "exploration_noise",
        "target_noise",
        "target_noise_clip",
        "actor_prior_weight",
        "max_grad_norm",
        "clipping_epsilon",
    }
)
UNIT_INTERVAL = frozenset({"discount", "tau", "gae_lambda"})  # (0, 1]
# Fields whose value is one of a few names (None allowed where the field is nullable).
CHOICES: dict[str, tuple[str, ...]] = {"learning_rate_schedule": ("NONE", "ADAPTIVE_KL")}
HIDDEN_SIZES = frozenset(
    {"actor_hidden_sizes", "critic_hidden_sizes", "policy_hidden_sizes", "value_hidden_sizes"}
)


def did_you_mean(name: str, options: Iterable[str]) -> str:
    """`` (did you mean 'x'?)`` for the closest of ``options``, or ''."""
    close = difflib.get_close_matches(name, list(options), n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _type_name(value: Any) -> str:
    return f"{value!r} ({type(value).__name__})"


def coerce_like(value: Any, old: Any, flag: str, nullable: bool = False) -> Any:
    """``value`` as the type of the key's current value ``old`` (int -> float, list -> tuple);
    None passes for a ``nullable`` key (one whose None means something, e.g. "never").

    Raises UsageError when the types do not match (a bool is not a number here).
    """
    if old is None or (nullable and value is None):
        return value
    if isinstance(old, bool):
        if isinstance(value, bool):
            return value
        raise UsageError(f"{flag}: expected True or False, got {_type_name(value)}")
    if isinstance(old, int):
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise UsageError(f"{flag}: expected an integer, got {_type_name(value)}")
    if isinstance(old, float):
        if isinstance(value, int | float) and not isinstance(value, bool):
            return float(value)
        raise UsageError(f"{flag}: expected a number, got {_type_name(value)}")
    if isinstance(old, str):
        if isinstance(value, str):
            return value
        raise UsageError(f"{flag}: expected a string, got {_type_name(value)}")
    if isinstance(old, tuple | list):
        if not isinstance(value, tuple | list):
            raise UsageError(f"{flag}: expected a list like {list(old)}, got {_type_name(value)}")
        if old:
            value = [coerce_like(v, old[0], flag) for v in value]
        return tuple(value) if isinstance(old, tuple) else list(value)
    if isinstance(old, Mapping):
        raise UsageError(f"{flag}: is a section, not a value (set one of its keys)")
    return value


def coerce_to_hint(value: Any, hint: Any, flag: str) -> Any:
    """``value`` checked against a dataclass field's type hint (int, float, bool, str,
    ``tuple[int, ...]``, ``X | None``)."""
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        arms = typing.get_args(hint)
        if value is None and type(None) in arms:
            return None
        errors = []
        for arm in arms:
            if arm is type(None):
                continue
            try:
                return coerce_to_hint(value, arm, flag)
            except UsageError as e:
                errors.append(str(e))
        raise UsageError(errors[0] if errors else f"{flag}: bad value {_type_name(value)}")
    if origin is tuple:
        (elem, *_) = typing.get_args(hint) or (Any,)
        if not isinstance(value, tuple | list):
            raise UsageError(f"{flag}: expected a list like [256, 256], got {_type_name(value)}")
        return tuple(coerce_to_hint(v, elem, flag) for v in value)
    samples = {bool: True, int: 1, float: 1.0, str: ""}
    if hint in samples:
        return coerce_like(value, samples[hint], flag)
    return value


def check_range(name: str, value: Any, flag: str) -> None:
    """Raises UsageError when a named field's value is out of its range (see the tables)."""
    if value is None:
        return
    if name in AT_LEAST_1 and value < 1:
        raise UsageError(f"{flag} must be >= 1 (got {value})")
    if name in AT_LEAST_0 and value < 0:
        raise UsageError(f"{flag} must be >= 0 (got {value})")
    if name in POSITIVE and not value > 0:
        raise UsageError(f"{flag} must be > 0 (got {value})")
    if name in NON_NEGATIVE and not value >= 0:
        raise UsageError(f"{flag} must be >= 0 (got {value})")
    if name in UNIT_INTERVAL and not 0 < value <= 1:
        raise UsageError(f"{flag} must be in (0, 1] (got {value})")
    if name in CHOICES and value not in CHOICES[name]:
        raise UsageError(f"{flag} must be one of {', '.join(CHOICES[name])} (got {value!r})")
    if name in HIDDEN_SIZES and any(v < 1 for v in value):
        raise UsageError(f"{flag}: every layer size must be >= 1 (got {list(value)})")


def agent_overrides(
    cls: type, overrides: Sequence[tuple[str, Any]], fixed: Iterable[str] = ()
) -> dict[str, Any]:
    """``--agent.KEY=VALUE`` pairs checked against the dataclass ``cls``: known field,
    not one the trainer sets (``fixed``), value of the field's type. Returns {field: value}."""
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    out = {}
    for key, value in overrides:
        flag = f"--agent.{key}"
        if key not in names:
            raise UsageError(f"{flag}: no such agent key{did_you_mean(key, names)}")
        if key in fixed:
            raise UsageError(f"{flag}: set by the trainer, not an override")
        out[key] = coerce_to_hint(value, hints[key], flag)
    return out


def check_agent_config(cfg: Any, flags: Mapping[str, str] | None = None) -> None:
    """Every field of a config dataclass in range; ``flags`` maps a field to the flag that
    set it (for the message), default ``--agent.<field>``."""
    flags = flags or {}
    for f in dataclasses.fields(cfg):
        check_range(f.name, getattr(cfg, f.name), flags.get(f.name, f"--agent.{f.name}"))
