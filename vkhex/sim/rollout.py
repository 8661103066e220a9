"""Batched evaluation rollouts of the env under a fixed gait or a policy.

Library code (no file I/O) behind ``python -m eval.rollout``, ``python -m
eval.gait_sweep`` and the tests.

Time base. One env step is one policy decision (``env.ticks_per_step`` 100 Hz ticks with
the action held, ``env.dt`` s); a rollout is a whole number of decisions
(``num_decisions(env, seconds)``), and what it returns is tick-resolution: arrays
[T, B, ...] with T = decisions x ``env.ticks_per_step``, one row per tick,
``env.tick_dt`` s apart. Everything here that takes a ``dt`` (``summarize``,
``gait_cycles``) means that tick spacing.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import jax
import jax.numpy as jp
import ml_collections
import numpy as np

from vkhex.robot import gait
from vkhex.sim import env as env_lib
from vkhex.sim.env import VkHexEnv

Policy = Callable[[jax.Array], jax.Array]  # obs [env.observation_size] -> action [7]
Rollout = Callable[..., dict[str, jax.Array]]

_GRAVITY = 9.81


def eval_config(
    randomize: bool = False,
    initial_gait: str | None = None,
    base: ml_collections.ConfigDict | None = None,
) -> ml_collections.ConfigDict:
    """Env config for evaluation.

    randomize=False: nominal model, no sensor noise, no pushes (a clean measurement).
    randomize=True: paper Table 3 randomization (applied by ``make_rollout(...,
    randomize=True)``), Table 4 sensor noise and §4.1 pushes, as in training.
    initial_gait: the env's ``initial_gait`` (default: the config's). A rhythmic-gait
    rollout passes the gait's own name, so that it starts in that gait instead of
    slewing from the default's random offsets; "action" starts in the first action's.
    base: the config to start from (e.g. a trained run's env config, so that a
    policy is evaluated on the planner it was trained with); default
    ``vkhex.sim.env.default_config()``. Copied, never modified.
    """
    cfg = env_lib.default_config() if base is None else ml_collections.ConfigDict(base.to_dict())
    cfg.noise.enabled = randomize
    cfg.push.enabled = randomize
    # A privileged critic is training-only: the policy acts on its own observation.
    cfg.privileged_critic = False
    cfg.randomization.enabled = randomize
    if initial_gait is not None:
        cfg.initial_gait = initial_gait
    return cfg


def rhythmic_action(env: VkHexEnv, name: str, speed: float) -> jax.Array:
    """[7] fixed action of a rhythmic gait walking at ``speed`` m/s on ``env``'s planner
    (``vkhex.robot.gait.rhythmic_action``; with ``gait.step_residual`` the env's command
    must then be ``speed``)."""
    return gait.rhythmic_action(name, speed, env._gait_params, jp)


def rhythmic_action_within_reach(env: VkHexEnv, name: str, speed: float) -> jax.Array:
    """``rhythmic_action`` at ``speed``, or at the gait's longest step where that is too
    slow (the wave above ~0.41 m/s): the gait as fast as it goes."""
    params = env._gait_params
    duty = gait.RHYTHMIC_GAITS[name][0]
    top = params.step_length_max / ((1.0 - duty) * params.cycle_time)
    return rhythmic_action(env, name, min(speed, 0.999 * top))


def num_decisions(env: VkHexEnv, seconds: float) -> int:
    """Decisions (env steps) that cover ``seconds`` s of robot time: ceil(seconds /
    env.dt), at least 1. The rollout is then up to one decision longer than asked."""
    return max(1, math.ceil(float(seconds) / env.dt - 1e-9))


def warmup_ticks(env: VkHexEnv, seconds: float, num_ticks: int) -> int:
    """Ticks of a ``seconds`` s warm-up, clipped to half a rollout of ``num_ticks``."""
    return min(int(round(float(seconds) / env.tick_dt)), num_ticks // 2)


def vmap_over_models(env: VkHexEnv, fn: Callable[..., Any], out_axes: int = 0):
    """``fn(key, *args)`` of one rollout, vmapped over rollouts that each run on their own
    Table 3 model: returns ``batched(keys [B, 2], *args [B, ...])``. Each key is split into
    the model's draw (``env.randomization_fn``) and the rollout's own key; ``env.sys`` is
    swapped for the rollout's model while ``fn`` traces (Brax's
    ``DomainRandomizationVmapWrapper`` pattern)."""

    def batched(keys, *args):
        k_sys, k_env = jax.vmap(lambda k: tuple(jax.random.split(k)))(keys)
        sys_v, in_axes = env.randomization_fn(env.sys, k_sys)

        def with_sys(sys, key, *rest):
            nominal = env.sys
            env.sys = sys
            try:
                return fn(key, *rest)
            finally:
                env.sys = nominal

        axes = (in_axes, 0, *(0 for _ in args))
        return jax.vmap(with_sys, in_axes=axes, out_axes=out_axes)(sys_v, k_env, *args)

    return batched


def make_rollout(
    env: VkHexEnv, policy: Policy | None, num_decisions: int, *, randomize: bool = False
) -> Rollout:
    """Returns jitted ``run(keys [B, 2], commands [B, 3], actions=None, params=None)
    -> dict of [T, B, ...]``, T = num_decisions x ``env.ticks_per_step`` ticks.

    num_decisions: env steps (policy decisions) per rollout; for a duration use
    ``num_decisions(env, seconds)``. Rows are 100 Hz ticks, ``env.tick_dt`` s apart:

    - per tick, from ``env.step_trace``: done (fell at or before this tick of its
      decision; a robot left lying is done again from the next decision's first tick),
      speed (along the command, m/s), power (W), swing [6], duty [6], offsets [6],
      qpos, x (qpos[:3]), command [3] (the target this tick tracked: with
      ``command.mode`` "ramp" it moves) and term/<condition> (the four terminations;
      a done tick with none of them is exploded physics);
    - per rollout, repeated on every tick: mass (summed from ``env.sys``, so CoT uses
      the randomized mass of each rollout); per decision, repeated on its ticks: action;
    - per decision, on ONE tick and zero on the others: reward and reward/<term>
      (eq. 15's weighted terms, summing to reward). That tick is the decision's last,
      or its first done tick when it fell (where the env's window ends), so sums over
      ticks are episode returns and a sum up to the first fall includes the fall's.

    params: when given, ``policy`` is called as ``policy(params, obs)`` and params are
    an argument of the compiled function, so many checkpoints of one run share one
    compilation (``eval.track --all-steps``); otherwise ``policy(obs)``.

    actions: optional [B, 7] fixed open-loop action per rollout; when given it
    replaces ``policy`` (which may then be None), so one compiled function serves
    a whole speed sweep. With a policy, a row of NaN in ``actions`` is a rollout of the
    policy: the policy and fixed gaits then share one batch and one compilation
    (``sweep_many``). randomize: each rollout runs on its own Table 3 model
    drawn by ``env.randomization_fn`` from its key (Brax's
    ``DomainRandomizationVmapWrapper`` pattern: the env's step reads ``env.sys``,
    which is swapped for the per-rollout model while tracing). The env's config
    decides noise and pushes (see ``eval_config``). After a fall the robot is left
    where it lies (no auto-reset).
    """
    if randomize and env.randomization_fn is None:
        raise ValueError("randomize=True needs an env with config.randomization.enabled")
    ticks = env.ticks_per_step

    def act(obs: jax.Array, fixed: jax.Array | None, params: Any) -> jax.Array:
        if fixed is not None and policy is None:
            return fixed
        learned = policy(obs) if params is None else policy(params, obs)
        if fixed is None:
            return learned
        return jp.where(jp.any(jp.isnan(fixed)), learned, fixed)

    def one(key: jax.Array, command: jax.Array, fixed: jax.Array | None, params: Any):
        # Batched from the first trace of the decision scan (see env_lib.batched_like).
        state = env_lib.batched_like(env.set_command(env.reset(key), command), key)

        def body(state, _):
            action = act(state.obs, fixed, params)
            nxt, per_tick = env.step_trace(state, action)
            fell = per_tick["done"] > 0
            end = jp.where(jp.any(fell), jp.argmax(fell), ticks - 1)
            on_end = (jp.arange(ticks) == end).astype(jp.float32)
            decision = {"reward": nxt.reward}
            decision.update({k: v for k, v in nxt.metrics.items() if k.startswith("reward/")})

            def repeat(x: jax.Array) -> jax.Array:
                return jp.broadcast_to(x, (ticks, *jp.shape(x)))

            out = {
                **per_tick,
                "x": per_tick["qpos"][:, :3],
                "action": repeat(action),
                "mass": repeat(jp.sum(env.sys.body_mass)),
                **{k: on_end * v for k, v in decision.items()},
            }
            return nxt.replace(done=jp.zeros_like(nxt.done)), out

        _, traj = jax.lax.scan(body, state, None, length=num_decisions)
        # [decisions, ticks, ...] -> [decisions x ticks, ...]
        return jax.tree.map(lambda x: x.reshape(-1, *x.shape[2:]), traj)

    if randomize:

        def batched(keys, commands, actions, params):
            one_model = lambda k, c, a: one(k, c, a, params)  # noqa: E731
            return vmap_over_models(env, one_model, out_axes=1)(keys, commands, actions)

    else:

        def batched(keys, commands, actions, params):
            return jax.vmap(lambda k, c, a: one(k, c, a, params), out_axes=1)(
                keys, commands, actions
            )

    jitted = jax.jit(batched)

    def run(
        keys: jax.Array,
        commands: jax.Array,
        actions: jax.Array | None = None,
        params: Any = None,
    ):
        if actions is None and policy is None:
            raise ValueError("make_rollout(policy=None) needs per-rollout actions")
        return jitted(keys, commands, actions, params)

    run.jitted = jitted  # the jitted function itself (.trace / .lower, e.g. in tests)
    return run


def _fall_reason(traj: dict[str, np.ndarray], b: int, t: int) -> str | None:
    """Termination terms active at tick t of rollout b, joined by "+" ("nan": done with
    none of them, i.e. exploded physics; None if traj logs no terms)."""
    names = [k.removeprefix("term/") for k in traj if k.startswith("term/") and k != "term/fell"]
    if not names:
        return None
    hit = [n for n in names if traj[f"term/{n}"][t, b] > 0]
    return "+".join(hit) if hit else "nan"


def summarize(
    traj: dict[str, np.ndarray],
    mass: float,
    dt: float,
    warmup_steps: int,
    ticks_per_decision: int | None = None,
    periodic: Sequence[int] = (),
) -> list[dict[str, float]]:
    """Per-rollout figures from ``make_rollout`` output (arrays [T, B, ...], rows dt s
    apart: ``env.tick_dt`` for make_rollout's ticks; warmup_steps counts rows).

    mean_speed: along the commanded heading (body frame) after warm-up, m/s;
    fell: any termination (fall_time: end of the first terminated row, s;
    fall_reason: its ``term/*`` conditions where traj holds them);
    cot: sum |tau w| dt / (m g distance) over the same window (mass in kg;
    traj["mass"] [T, B], the rollout's own model mass, overrides it where present);
    duty_factor and phase_offsets: time-averaged latched values (offsets as a
    circular mean, cycles in [0, 1), legs 2..6); world_speed_x: world-frame x
    displacement over the window / its duration, m/s (a check on heading drift);
    return: the episode return from reset (warm-up included) up to and including
    the first terminated row, as training counts it (make_rollout puts a decision's
    reward on its fall tick), and ``return/<term>`` its eq. 15 terms (where traj
    holds ``reward/<term>``; they sum to return); clearance_min: the neighbouring legs'
    smallest gap (``terminations.self_clearance``, m; below 0 they touched) over the window
    up to and including the first terminated row, where traj holds ``clearance``.

    With ``ticks_per_decision`` (rows per policy decision; traj's rows then start at a
    decision) and traj["action"], over the decisions that start after the warm-up and end
    before the first terminated row: decision_speed_sd, the S.D. (ddof 0) of the
    decisions' mean speeds (how steadily the gait walks from one decision to the next;
    nan with fewer than 2), and action_change, per action entry the mean |a_k - a_k-1|
    over consecutive decisions (the short way round the circle [-1, 1) on the
    ``periodic`` entries; nan with fewer than 2 decisions).
    """
    traj = {k: np.asarray(v) for k, v in traj.items()}
    out = []
    for b in range(traj["done"].shape[1]):
        done = traj["done"][:, b] > 0
        fell = bool(done.any())
        w = slice(warmup_steps, None)
        m = float(traj["mass"][0, b]) if "mass" in traj else mass
        speed = traj["speed"][w, b]
        energy = float(np.sum(traj["power"][w, b]) * dt)
        distance = float(np.sum(speed) * dt)
        cot = energy / (m * _GRAVITY * distance) if distance > 1e-6 else float("inf")
        off = traj["offsets"][w, b]
        mean_off = (np.angle(np.mean(np.exp(2j * np.pi * off), axis=0)) / (2 * np.pi)) % 1.0
        row = {
            "mean_speed": float(np.mean(speed)),
            "fell": fell,
            "fall_time": float((np.argmax(done) + 1) * dt) if fell else None,
            "fall_reason": _fall_reason(traj, b, int(np.argmax(done))) if fell else None,
            "cot": cot,
            "duty_factor": float(np.mean(traj["duty"][w, b])),
            "phase_offsets": [float(x) for x in mean_off[1:]],
            "distance": distance,
        }
        end = int(np.argmax(done)) + 1 if fell else len(done)  # rows up to the first fall
        if "reward" in traj:
            row["return"] = float(np.sum(traj["reward"][:end, b]))
            for k in (k for k in traj if k.startswith("reward/")):
                row["return/" + k.removeprefix("reward/")] = float(np.sum(traj[k][:end, b]))
        if "clearance" in traj:
            gaps = traj["clearance"][min(warmup_steps, end - 1) : end, b]
            row["clearance_min"] = float(np.min(gaps))
        if ticks_per_decision is not None and "action" in traj:
            row.update(
                # end - 1: the fall's row is not a whole decision of walking
                _decision_steadiness(
                    traj, b, warmup_steps, end - int(fell), ticks_per_decision, periodic
                )
            )
        if "x" in traj:
            x = traj["x"][:, b, 0]
            start = x[warmup_steps - 1] if warmup_steps > 0 else x[0]
            span = (len(x) - max(warmup_steps, 1)) * dt
            row["world_speed_x"] = float((x[-1] - start) / span) if span > 0 else float("nan")
        out.append(row)
    return out


def _decision_steadiness(
    traj: dict[str, np.ndarray],
    b: int,
    start_row: int,
    end_row: int,
    ticks: int,
    periodic: Sequence[int],
) -> dict[str, Any]:
    """``summarize``'s decision_speed_sd and action_change of rollout b: the decisions
    whose rows lie within [start_row, end_row)."""
    first = -(-start_row // ticks)  # the first decision starting at or after start_row
    last = end_row // ticks  # decisions before this one end by end_row
    k = np.arange(first, last)
    if len(k) < 2:
        nan = float("nan")
        return {"decision_speed_sd": nan, "action_change": [nan] * traj["action"].shape[-1]}
    speeds = np.array([np.mean(traj["speed"][i * ticks : (i + 1) * ticks, b]) for i in k])
    actions = np.asarray(traj["action"][k * ticks, b], np.float64)
    change = np.diff(actions, axis=0)
    circular = np.isin(np.arange(actions.shape[-1]), list(periodic))
    change = np.where(circular, np.mod(change + 1.0, 2.0) - 1.0, change)
    return {
        "decision_speed_sd": float(np.std(speeds)),
        "action_change": [float(x) for x in np.abs(change).mean(0)],
    }


def _mean_sd(values: Sequence[float]) -> tuple[float | None, float | None]:
    """Mean and sample S.D. (ddof=1; 0 for one value); None where a value is not finite."""
    v = np.asarray(values, dtype=np.float64)
    if v.size == 0 or not np.all(np.isfinite(v)):
        return None, None
    sd = float(np.std(v, ddof=1)) if v.size > 1 else 0.0
    return float(np.mean(v)), sd


def aggregate(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Mean and S.D. over rollouts of ``summarize`` rows.

    fell: True if any rollout fell (fell_fraction gives how many, fall_reasons the
    distinct ``fall_reason`` strings); clearance_worst: the smallest clearance_min of any
    rollout; cot: None where
    any rollout did not move (infinite CoT); phase_offsets: circular mean, cycles.
    """
    out: dict[str, Any] = {}
    returns = sorted({k for r in rows for k in r if k == "return" or k.startswith("return/")})
    keys = (
        "mean_speed",
        "cot",
        "duty_factor",
        "world_speed_x",
        "clearance_min",
        "decision_speed_sd",
        *returns,
    )
    for key in keys:
        if all(key in r for r in rows):
            out[key], out[f"{key}_sd"] = _mean_sd([r[key] for r in rows])
    if rows and all("clearance_min" in r for r in rows):
        out["clearance_worst"] = float(min(r["clearance_min"] for r in rows))
    fells = [bool(r["fell"]) for r in rows]
    out["fell"] = any(fells)
    out["fell_fraction"] = float(np.mean(fells)) if fells else 0.0
    reasons = {r.get("fall_reason") for r in rows if r["fell"] and r.get("fall_reason")}
    out["fall_reasons"] = sorted(reasons)
    if rows and all("action_change" in r for r in rows):
        change = np.asarray([r["action_change"] for r in rows], dtype=np.float64)
        out["action_change"] = [float(x) for x in change.mean(0)]
    off = np.asarray([r["phase_offsets"] for r in rows], dtype=np.float64)
    mean_off = (np.angle(np.mean(np.exp(2j * np.pi * off), axis=0)) / (2 * np.pi)) % 1.0
    out["phase_offsets"] = [float(x) for x in mean_off]
    return out


def rollout_keys(seed: int, num_rollouts: int) -> jax.Array:
    """[num_rollouts, 2] keys; rollout i of seed s is the same in every call."""
    return jax.random.split(jax.random.PRNGKey(seed), num_rollouts)


def evaluate(
    env: VkHexEnv,
    run: Rollout,
    command: Sequence[float],
    *,
    seed: int = 0,
    num_rollouts: int = 1,
    warmup_seconds: float = 2.0,
    action: jax.Array | None = None,
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Runs ``num_rollouts`` rollouts at one command and summarizes them.

    command: [3] body-frame target velocity, m/s. action: optional [7] fixed
    action (for a ``make_rollout(env, None, ...)`` run). warmup_seconds is clipped
    to half the rollout. Returns (report, traj): report holds the ``aggregate``
    figures plus command, seed, warmup_seconds and the per-rollout list
    ``rollouts``; traj the raw [T, B, ...] tick arrays as NumPy.
    """
    keys = rollout_keys(seed, num_rollouts)
    commands = jp.tile(jp.asarray(command, jp.float32)[None], (num_rollouts, 1))
    actions = None if action is None else jp.tile(jp.asarray(action)[None], (num_rollouts, 1))
    traj = jax.tree.map(np.asarray, run(keys, commands, actions))
    warmup = warmup_ticks(env, warmup_seconds, traj["done"].shape[0])
    mass = float(np.sum(env.mj_model.body_mass))
    rows = summarize(traj, mass, env.tick_dt, warmup)
    report = aggregate(rows)
    report.update(
        command=[float(c) for c in command],
        seed=int(seed),
        num_rollouts=int(num_rollouts),
        warmup_seconds=warmup * env.tick_dt,
        rollouts=rows,
    )
    return report, traj


def json_safe(obj: Any) -> Any:
    """Replaces non-finite floats by None, recursively (strict JSON has no inf/nan)."""
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_safe(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def sweep_speeds(
    env: VkHexEnv,
    run: Rollout,
    name: str,
    speeds: Sequence[float],
    *,
    seeds: Sequence[int] = (0,),
    warmup_seconds: float = 2.0,
) -> list[dict[str, Any]]:
    """One rhythmic gait at many commanded speeds, all in one ``run`` call.

    ``sweep_actions`` with ``rhythmic_action(env, name, speed)``: a speed whose step
    would exceed ``step_length_max`` is not run; its row says so under ``skipped``.
    """
    return sweep_actions(
        env,
        run,
        speeds,
        lambda v: rhythmic_action(env, name, v),
        seeds=seeds,
        warmup_seconds=warmup_seconds,
    )


def sweep_actions(
    env: VkHexEnv,
    run: Rollout,
    speeds: Sequence[float],
    action_for: Callable[[float], jax.Array],
    *,
    seeds: Sequence[int] = (0,),
    warmup_seconds: float = 2.0,
) -> list[dict[str, Any]]:
    """A fixed action per commanded speed (+x), all speeds in one ``run`` call.

    run: ``make_rollout(env, None, ...)`` (fixed per-rollout actions). action_for(v):
    the [7] action at speed v; a ValueError skips the speed (its row says why under
    ``skipped``). Each speed runs once per seed (key ``PRNGKey(seed)`` folded with the
    speed's index, so adding a speed does not change the others). Returns one row
    per speed: cmd (m/s) plus ``aggregate`` figures over its seeds.
    """
    rows = sweep_many(
        env, run, speeds, {"actions": action_for}, seeds=seeds, warmup_seconds=warmup_seconds
    )
    return rows["actions"]


def sweep_many(
    env: VkHexEnv,
    run: Rollout,
    speeds: Sequence[float],
    entries: Mapping[str, Callable[[float], jax.Array] | None],
    *,
    seeds: Sequence[int] = (0,),
    warmup_seconds: float = 2.0,
    params: Any = None,
    keep_rollouts: bool = False,
    pass_actions: bool = False,
) -> dict[str, list[dict[str, Any]]]:
    """Several fixed gaits and / or the policy at many commanded speeds (+x), all in one
    ``run`` call (one compilation for all of them).

    entries: name -> action_for(v), the [7] fixed action at speed v (a ValueError skips
    the speed: its row says why under ``skipped``), or None for the policy of ``run``
    (then ``make_rollout(env, policy, ...)``; its rollouts get NaN rows of ``actions``).
    Rollout (speed i, seed s) of every entry gets the key ``PRNGKey(s)`` folded with i,
    so with ``randomize`` every entry meets the same model at a given speed and seed,
    and adding a speed does not change the others. params: passed to ``run`` (see
    ``make_rollout``). Returns {name: one row per speed}: cmd (m/s), num_rollouts and
    ``aggregate`` figures over its seeds (with ``keep_rollouts``, also ``rollouts``: the
    ``summarize`` row of each seed, in ``seeds`` order, for paired comparisons).
    pass_actions: pass ``actions`` (NaN rows for the policy) even when no entry is fixed,
    so that policy-only calls and calls with fixed entries of the same batch size share
    one compiled ``run`` (``eval.track --zero-action``).
    """
    out: dict[str, list[dict[str, Any]]] = {}
    keys, commands, actions, owner = [], [], [], []
    any_fixed = False
    for name, action_for in entries.items():
        rows = out[name] = []
        for i, v in enumerate(speeds):
            if action_for is None:
                action = jp.full((env.action_size,), jp.nan, jp.float32)
            else:
                try:
                    action = jp.asarray(action_for(float(v)), jp.float32)
                except ValueError as e:
                    rows.append({"cmd": float(v), "skipped": str(e)})
                    continue
                any_fixed = True
            rows.append({"cmd": float(v)})
            for s in seeds:
                keys.append(jax.random.fold_in(jax.random.PRNGKey(s), i))
                commands.append(jp.array([v, 0.0, 0.0], jp.float32))
                actions.append(action)
                owner.append((name, len(rows) - 1))
    if not keys:
        return out
    fixed = jp.stack(actions) if any_fixed or pass_actions else None
    traj = jax.tree.map(np.asarray, run(jp.stack(keys), jp.stack(commands), fixed, params=params))
    warmup = warmup_ticks(env, warmup_seconds, traj["done"].shape[0])
    per = summarize(
        traj,
        float(np.sum(env.mj_model.body_mass)),
        env.tick_dt,
        warmup,
        ticks_per_decision=env.ticks_per_step,
        periodic=env.periodic_entries,
    )
    for name, rows in out.items():
        for r, row in enumerate(rows):
            mine = [p for p, o in zip(per, owner, strict=True) if o == (name, r)]
            if mine:
                row.update(aggregate(mine))
                row["num_rollouts"] = len(mine)
                if keep_rollouts:
                    row["rollouts"] = mine
    return out


def tracks(row: dict[str, Any], tolerance: float) -> bool:
    """True where a sweep row ran, never fell, and |mean_speed - cmd| <= tolerance * cmd."""
    if "skipped" in row or row.get("fell", True) or row.get("mean_speed") is None:
        return False
    return abs(row["mean_speed"] - row["cmd"]) <= tolerance * row["cmd"]


def tracking_range(rows: Sequence[dict[str, Any]], tolerance: float = 0.15) -> dict[str, Any]:
    """Commanded speeds (m/s) where ``tracks`` holds: min, max, the list, and whether
    every run speed between min and max passes (contiguous)."""
    run_rows = [r for r in rows if "skipped" not in r]
    ok = [tracks(r, tolerance) for r in run_rows]
    passing = [r["cmd"] for r, good in zip(run_rows, ok, strict=True) if good]
    if not passing:
        return {"min": None, "max": None, "speeds": [], "contiguous": False}
    idx = [i for i, good in enumerate(ok) if good]
    return {
        "min": min(passing),
        "max": max(passing),
        "speeds": passing,
        "contiguous": all(ok[idx[0] : idx[-1] + 1]),
    }


def sweep_policy(
    env: VkHexEnv,
    run: Rollout,
    speeds: Sequence[float],
    *,
    seeds: Sequence[int] = (0,),
    warmup_seconds: float = 2.0,
    params: Any = None,
    pass_actions: bool = False,
) -> list[dict[str, Any]]:
    """A policy at many commanded speeds (+x), all in one ``run`` call.

    run: ``make_rollout(env, policy, ...)``. Keys as in ``sweep_speeds``
    (``PRNGKey(seed)`` folded with the speed's index), so with ``randomize`` a
    policy and a rhythmic gait at the same speed and seed meet the same model.
    params: passed to ``run`` (see ``make_rollout``); pass_actions: see ``sweep_many``.
    Returns one row per speed: cmd (m/s), num_rollouts and ``aggregate`` figures.
    """
    rows = sweep_many(
        env,
        run,
        speeds,
        {"policy": None},
        seeds=seeds,
        warmup_seconds=warmup_seconds,
        params=params,
        pass_actions=pass_actions,
    )
    return rows["policy"]


def speed_status(row: dict[str, Any], tolerance: float = 0.15) -> str:
    """Why a sweep row's CoT is (not) comparable: "ok" (``tracks``), else
    "step_too_long" (not run), "fell" (any rollout) or "speed_error"."""
    if "skipped" in row:
        return "step_too_long"
    if row.get("fell", True):
        return "fell"
    return "ok" if tracks(row, tolerance) else "speed_error"


# Weight of the duty-factor term in ``gait_distance`` (the offsets get 1 - this).
# Duty is what the paper reads off Fig. 10 first ("a different duty cycle and
# phase difference"), and unlike the offsets it does not depend on which of
# several equivalent leg orders a gait uses, so it gets half the weight although
# it is one number of six.
GAIT_DISTANCE_DUTY_WEIGHT = 0.5


def gait_distance(
    duty: float,
    offsets: Sequence[float],
    name: str,
    duty_weight: float = GAIT_DISTANCE_DUTY_WEIGHT,
) -> float:
    """Distance of a gait (P_swing, offsets of legs 2..6) to ``gait.RHYTHMIC_GAITS[name]``.

    d = sqrt(w (P - P_g)^2 + (1 - w) mean_i wrap(Δφ_i - Δφ_g,i)^2), in cycles:
    duty and offsets are both fractions of the gait cycle; wrap takes the signed
    shortest way round the circle, [-1/2, 1/2). w = duty_weight. Between the
    rhythmic gaits themselves (w = 1/2) d is 0.18 (wave-quadruped), 0.26
    (quadruped-tripod) and 0.32 (wave-tripod).
    """
    duty_g, offsets_g = gait.RHYTHMIC_GAITS[name]
    diff = np.asarray(offsets, np.float64) - np.asarray(offsets_g, np.float64)
    wrapped = diff - np.floor(diff + 0.5)
    sq = duty_weight * (duty - duty_g) ** 2 + (1.0 - duty_weight) * np.mean(wrapped**2)
    return float(np.sqrt(sq))


def nearest_gait(
    duty: float, offsets: Sequence[float], duty_weight: float = GAIT_DISTANCE_DUTY_WEIGHT
) -> tuple[str, float, dict[str, float]]:
    """(name, distance, {name: distance}) of the rhythmic gait nearest by ``gait_distance``."""
    dists = {n: gait_distance(duty, offsets, n, duty_weight) for n in gait.RHYTHMIC_GAITS}
    name = min(dists, key=dists.get)
    return name, dists[name], dists


def gait_match_radius(duty_weight: float = GAIT_DISTANCE_DUTY_WEIGHT) -> float:
    """Half the smallest ``gait_distance`` between two rhythmic gaits (0.091 at w = 1/2).

    A gait within it of a rhythmic gait is "like" that gait in a strong sense: by
    the triangle inequality no other rhythmic gait can be as near.
    """
    names = list(gait.RHYTHMIC_GAITS)
    return 0.5 * min(
        gait_distance(*gait.RHYTHMIC_GAITS[a], b, duty_weight)
        for i, a in enumerate(names)
        for b in names[i + 1 :]
    )


def _circular_mean(x: np.ndarray, axis: int = 0) -> np.ndarray:
    """Circular mean of phases in cycles, into [0, 1)."""
    return (np.angle(np.mean(np.exp(2j * np.pi * x), axis=axis)) / (2 * np.pi)) % 1.0


def gait_cycles(
    traj: dict[str, np.ndarray],
    dt: float,
    cycle_time: float,
    b: int = 0,
    duty_weight: float = GAIT_DISTANCE_DUTY_WEIGHT,
) -> list[dict[str, Any]]:
    """Per-gait-cycle figures of rollout b of ``make_rollout`` output ([T, B, ...], rows
    dt s apart: ``env.tick_dt``).

    The reference clock (leg 1) starts at 0 and runs at 1/cycle_time, so cycle k
    is [k T, (k + 1) T): leg 1 lifts off at the start of each; a trailing partial
    cycle is left out. Per cycle: t_start, t_end (s); command and speed, the mean
    commanded and measured speed along the heading (m/s); duty, the mean latched
    P_swing over legs and time; offsets, the circular mean of the realized offsets
    of legs 2..6 (cycles); swing_fraction [6], the time share each leg swung;
    nearest_gait, distance and distances (``nearest_gait``); close, distance <=
    ``gait_match_radius``; fell, whether a termination happened in or before the
    cycle.
    """
    radius = gait_match_radius(duty_weight)
    per = int(round(cycle_time / dt))
    num = traj["done"].shape[0] // per
    fell_by = np.cumsum(np.asarray(traj["done"])[:, b] > 0) > 0
    out = []
    for k in range(num):
        w = slice(k * per, (k + 1) * per)
        duty = float(np.mean(traj["duty"][w, b]))
        offsets = [float(x) for x in _circular_mean(np.asarray(traj["offsets"][w, b, 1:]))]
        name, dist, dists = nearest_gait(duty, offsets, duty_weight)
        row = {
            "cycle": k,
            "t_start": k * per * dt,
            "t_end": (k + 1) * per * dt,
            "speed": float(np.mean(traj["speed"][w, b])),
            "duty": duty,
            "offsets": offsets,
            "swing_fraction": [float(x) for x in np.mean(traj["swing"][w, b], axis=0)],
            "nearest_gait": name,
            "distance": dist,
            "distances": dists,
            "close": dist <= radius,
            "fell": bool(fell_by[w.stop - 1]),
        }
        if "command" in traj:
            cmd = np.asarray(traj["command"][w, b, :2])
            row["command"] = float(np.mean(np.linalg.norm(cmd, axis=-1)))
        out.append(row)
    return out
