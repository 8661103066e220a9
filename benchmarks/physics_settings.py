"""Physics settings of assets/vkhex.xml: what each costs and whether the robot still walks.

    python -m benchmarks.physics_settings --variants before,euler --checks throughput
        [--batch-sizes 32] [--json PATH]
    python -m benchmarks.physics_settings --variants euler --checks sweep,sim2sim,smc

Each variant is assets/vkhex.xml with its ``<option>`` element replaced (``VARIANTS``,
relative to the settings before issue 13, ``before``; the committed file holds
``euler_iter2_ls6`` since the 2026-12-23 session, ``committed`` names it) and any ``EDITS``; it is
written to a temporary copy of ``assets/`` and ``vkhex.constants.ROBOT_XML`` /
``SCENE_XML`` point there while its checks run, so the env, the rollouts, the
native-MuJoCo evaluations and the deploy runtime all read it as they read the committed
file. Checks (each in this process, one variant after another):

* ``interleaved`` (alone): every variant's env unroll (and, with ``--go1``, Playground's
  Go1) compiled first, then timed in turns, ``--rounds`` rounds of ``--calls`` calls each,
  at each of ``--batch-sizes``: the figures side by side under the same load.
* ``throughput``: ``benchmarks.env_throughput`` (env with the hierarchy, and bare
  ``mjx.step``) at ``--batch-sizes``; robot-seconds per wall-second = env steps/s x the
  seconds an env step covers (vkhex: one decision, ``env.dt``; Go1: its 0.02 s ctrl_dt).
* ``sweep``: ``eval.gait_sweep`` (every rhythmic gait's tracking range, nominal and
  randomized; ``--sweep-modes`` to narrow it).
* ``sim2sim``: the planner's fixed gaits on native MuJoCo through the NumPy deploy runtime
  (``eval.sim2sim``, nominal, ``SIM2SIM_SPEEDS``), once on the variant's own settings
  and once on the reference ``before`` (JSON keys ``*_committed``), against the MJX
  env's nominal rollouts of the variant at the same speeds: relative speed and CoT
  differences.
* ``native``: the same native-MuJoCo fixed-gait episodes at the variant's settings
  against ``before``'s, no MJX (cheap: what a setting changes).
* ``smc``: ``eval.joint_tracking``'s SMC-vs-PD comparison (air and floor scenarios, paper
  Table 4 noise and without): the SMC must beat the default PD under noise.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import pathlib
import re
import shutil
import tempfile
import time
from collections.abc import Iterator, Sequence
from typing import Any

from vkhex import constants

# name -> (option attributes, flags) replacing BASE_OPTION / BASE_FLAGS, the settings
# before issue 13 ("before": 2 ms, Newton 4 / 8, pyramidal, implicitfast, eulerdamp
# off). assets/vkhex.xml holds "euler_iter2_ls6" since the 2026-12-23 session
# ("committed" is the same): it walks as "before" did and runs 1.47x faster on the CPU.
_COMMITTED = {"integrator": "Euler", "iterations": "2", "ls_iterations": "6"}
VARIANTS: dict[str, tuple[dict[str, str], dict[str, str]]] = {
    "before": ({}, {}),
    "committed": (_COMMITTED, {}),
    "iter2_ls6": ({"iterations": "2", "ls_iterations": "6"}, {}),
    "iter2_ls4": ({"iterations": "2", "ls_iterations": "4"}, {}),
    "iter3_ls6": ({"iterations": "3", "ls_iterations": "6"}, {}),
    "iter1_ls5": ({"iterations": "1", "ls_iterations": "5"}, {}),
    "euler": ({"integrator": "Euler"}, {}),
    "nolimit": ({}, {"limit": "disable"}),
    "dt2.5ms": ({"timestep": "0.0025"}, {}),
    "dt5ms": ({"timestep": "0.005"}, {}),
    "euler_iter2_ls6": (_COMMITTED, {}),
    "euler_iter2_ls6_nolimit": (
        {"integrator": "Euler", "iterations": "2", "ls_iterations": "6"},
        {"limit": "disable"},
    ),
    "notorso": ({}, {}),
    "euler_iter2_ls6_nolimit_notorso": (
        {"integrator": "Euler", "iterations": "2", "ls_iterations": "6"},
        {"limit": "disable"},
    ),
    "euler_nolimit": ({"integrator": "Euler"}, {"limit": "disable"}),
    "euler_nolimit_iter3_ls6": (
        {"integrator": "Euler", "iterations": "3", "ls_iterations": "6"},
        {"limit": "disable"},
    ),
    "euler_iter3_ls6": ({"integrator": "Euler", "iterations": "3", "ls_iterations": "6"}, {}),
    "dt2.5ms_euler_iter2_ls6": (
        {"timestep": "0.0025", "integrator": "Euler", "iterations": "2", "ls_iterations": "6"},
        {},
    ),
    "dt5ms_euler_iter2_ls6": (
        {"timestep": "0.005", "integrator": "Euler", "iterations": "2", "ls_iterations": "6"},
        {},
    ),
}
# name -> (old, new) text replacements in vkhex.xml besides the option (contact set).
EDITS: dict[str, tuple[tuple[str, str], ...]] = {
    # The torso box's floor contact (4 box-plane contacts, 16 of the 58 constraint rows):
    # the terminations are geometric (vkhex.robot.terminations), so it acts only after an
    # episode has ended; without it a fallen robot sinks through the floor.
    "notorso": (
        (
            'contype="0" conaffinity="1" rgba="0.85 0.5 0.15 1"',
            'contype="0" conaffinity="0" rgba="0.85 0.5 0.15 1"',
        ),
    ),  # fmt: skip
}
EDITS["euler_iter2_ls6_nolimit_notorso"] = EDITS["notorso"]
REFERENCE = "before"  # what sim2sim and native compare against
BASE_OPTION = {
    "timestep": "0.002",
    "iterations": "4",
    "ls_iterations": "8",
    "cone": "pyramidal",
    "integrator": "implicitfast",
}
BASE_FLAGS = {"eulerdamp": "disable"}
SIM2SIM_SPEEDS = {"tripod": (0.1, 0.2, 0.3, 0.4), "quadruped": (0.2, 0.3), "wave": (0.1, 0.2)}
_OPTION_RE = re.compile(r"<option\b.*?</option>", re.S)


def option_block(name: str) -> str:
    """The ``<option>`` element of a variant."""
    attrs, flags = VARIANTS[name]
    a = {**BASE_OPTION, **attrs}
    f = {**BASE_FLAGS, **flags}
    text = "<option " + " ".join(f'{k}="{v}"' for k, v in a.items()) + ">\n"
    text += "    <flag " + " ".join(f'{k}="{v}"' for k, v in f.items()) + "/>\n"
    return text + "  </option>"


def write_variant(name: str, where: pathlib.Path) -> pathlib.Path:
    """A copy of assets/ in ``where`` with the variant's option; returns the folder."""
    out = where / name
    shutil.copytree(constants.ASSETS_DIR, out, dirs_exist_ok=True)
    robot = out / constants.ROBOT_XML.name
    text = robot.read_text()
    if len(_OPTION_RE.findall(text)) != 1:
        raise RuntimeError(f"{robot}: expected one <option> element")
    text = _OPTION_RE.sub(option_block(name), text)
    for old, new in EDITS.get(name, ()):
        if text.count(old) != 1:
            raise RuntimeError(f"{robot}: expected {old!r} once")
        text = text.replace(old, new)
    robot.write_text(text)
    return out


@contextlib.contextmanager
def use_variant(name: str) -> Iterator[pathlib.Path]:
    """``vkhex.constants``' model paths point at the variant inside the block."""
    saved = constants.ROBOT_XML, constants.SCENE_XML
    with tempfile.TemporaryDirectory(prefix="vkhex-physics-") as tmp:
        folder = write_variant(name, pathlib.Path(tmp))
        constants.ROBOT_XML = folder / saved[0].name
        constants.SCENE_XML = folder / saved[1].name
        try:
            yield folder
        finally:
            constants.ROBOT_XML, constants.SCENE_XML = saved


# ---------------------------------------------------------------------- checks
def check_throughput(batch_sizes: Sequence[int], steps: int, bare: bool) -> dict[str, Any]:
    from benchmarks import env_throughput

    # Its rows carry robot-seconds per wall-second (env steps/s x env.dt, the decision).
    return env_throughput.run_benchmark(batch_sizes, steps=steps, log=print, bare=bare)


def interleaved_throughput(
    names: Sequence[str], batch: int, rounds: int, calls: int, unroll: int, go1: bool
) -> dict[str, Any]:
    """Env throughput of several variants (and Playground's Go1) side by side: every
    variant's jitted unroll is compiled first, then each round times ``calls`` calls of
    each in turn, so a load that changes during the run (a shared machine) reaches all
    alike. Per variant: the median over rounds of each round's median call."""
    import statistics

    import jax

    from benchmarks import env_throughput as et
    from vkhex.sim import env as vkenv

    fns: dict[str, Any] = {}
    for name in names:
        t0 = time.time()
        with use_variant(name):
            env = vkenv.VkHexEnv()
        reset, run = et.make_env_fns(env, batch, unroll, False, 0)
        keys = jax.random.split(jax.random.PRNGKey(0), batch)
        state = jax.block_until_ready(reset(keys))
        step_args, info = et._warm(run, lambda out: out, (state, jax.random.PRNGKey(1)))
        substeps = et.n_substeps(env) * env.ticks_per_step  # physics steps per env step
        fns[name] = (run, step_args, env.dt, substeps, info)
        print(f"{name}: compiled in {time.time() - t0:.0f} s", flush=True)
    if go1:
        genv, gcfg = et.load_go1()
        t0 = time.time()
        from mujoco_playground import wrapper

        wrapped = wrapper.wrap_for_brax_training(genv, episode_length=int(gcfg.episode_length))

        def grun(state, key):
            def tick(carry, _):
                state, key = carry
                key, k_act = jax.random.split(key)
                a = jax.random.uniform(k_act, (batch, genv.action_size), minval=-1.0, maxval=1.0)
                return (wrapped.step(state, a), key), None

            (state, key), _ = jax.lax.scan(tick, (state, key), None, length=unroll)
            return state, key

        grun = jax.jit(grun)
        gstate = jax.block_until_ready(
            jax.jit(wrapped.reset)(jax.random.split(jax.random.PRNGKey(0), batch))
        )
        # Go1's state after a step differs from reset's in dtype / weak type: two compiles.
        gargs, ginfo = et._warm(
            grun, lambda out: out, (gstate, jax.random.PRNGKey(1)), max_compiles=2
        )
        substeps = int(round(gcfg.ctrl_dt / gcfg.sim_dt))
        fns["go1"] = (grun, gargs, float(gcfg.ctrl_dt), substeps, ginfo)
        print(f"go1: compiled in {time.time() - t0:.0f} s", flush=True)
    per_round: dict[str, list[float]] = {n: [] for n in fns}
    loads = [list(os.getloadavg())]
    for r in range(rounds):
        for name, (run, step_args, *_rest) in fns.items():
            times = et._time_loop(run, lambda out: out, step_args, calls)
            per_round[name].append(statistics.median(times))
        loads.append(list(os.getloadavg()))
        print(
            f"round {r + 1}/{rounds}: "
            + ", ".join(f"{n} {batch * unroll / per_round[n][-1]:.0f} steps/s" for n in fns),
            flush=True,
        )
    out: dict[str, Any] = {
        "batch": batch,
        "unroll": unroll,
        "calls_per_round": calls,
        "rounds": rounds,
        "loadavg": loads,
        "variants": {},
    }
    for name, (_, _, dt, substeps, info) in fns.items():
        call = statistics.median(per_round[name])
        env_sps = batch * unroll / call
        out["variants"][name] = {
            "round_call_s": per_round[name],
            "call_s_median": call,
            "env_steps_per_s": env_sps,
            "physics_steps_per_s": env_sps * substeps,
            "robot_seconds_per_s": env_sps * dt,
            "env_step_s": dt,
            "physics_steps_per_env_step": substeps,
            "compile_s": info["compile_s"],
        }
    base = out["variants"].get(names[0])
    for v in out["variants"].values():
        if base is not None:
            v["robot_seconds_vs_first"] = v["robot_seconds_per_s"] / base["robot_seconds_per_s"]
        if "go1" in out["variants"]:
            v["vs_go1"] = v["robot_seconds_per_s"] / out["variants"]["go1"]["robot_seconds_per_s"]
    return out


def check_sweep(modes: Sequence[str]) -> dict[str, Any]:
    from eval import gait_sweep

    with tempfile.TemporaryDirectory() as tmp:
        out = gait_sweep.main(["--json", f"{tmp}/s.json", "--modes", *modes])
    return {"ranges": out["ranges"], "results": out["results"]}


def _bundle(tmp: pathlib.Path) -> Any:
    """A deploy bundle of a random-init policy made under the current model (only its
    env config, geometry and physics_dt matter: the checks drive fixed gaits)."""
    from vkhex import deploy
    from vkhex.learn import export

    run = export.write_random_run(tmp / "run", "sac", seed=1)
    npz = export.write_npz(export.make_bundle(run), tmp / "bundle.npz")
    return deploy.load_bundle(npz)


def _native(bundle: Any, seconds: float) -> dict[str, list[dict[str, Any]]]:
    from eval import sim2sim

    out = {}
    for gait, speeds in SIM2SIM_SPEEDS.items():
        rows = []
        for v in speeds:
            ep = sim2sim.run_episode(bundle, None, v, seconds, gait=gait)
            rows.append({"cmd": v, "mean_speed": ep["mean_speed"], "cot": ep["cot"],
                         "fell": bool(ep["fell"])})  # fmt: skip
        out[gait] = rows
    return out


def _mjx(seconds: float) -> dict[str, list[dict[str, Any]]]:
    from vkhex.sim import rollout
    from vkhex.sim.env import VkHexEnv

    out = {}
    for gait, speeds in SIM2SIM_SPEEDS.items():
        env = VkHexEnv(rollout.eval_config(False, initial_gait=gait))
        run = rollout.make_rollout(env, None, rollout.num_decisions(env, seconds))
        rows = rollout.sweep_speeds(env, run, gait, list(speeds), seeds=(0,), warmup_seconds=2.0)
        out[gait] = [{"cmd": r["cmd"], "mean_speed": r["mean_speed"], "cot": r["cot"],
                      "fell": bool(r["fell"])} for r in rows]  # fmt: skip
    return out


def _rel(a: float | None, b: float | None) -> float | None:
    if a is None or b is None or b == 0:
        return None
    return a / b - 1.0


def _from_sweep(sweep: dict[str, Any]) -> dict[str, list[dict[str, Any]]]:
    """The MJX rows at SIM2SIM_SPEEDS from a nominal gait sweep of the same variant."""
    out = {}
    for gait, speeds in SIM2SIM_SPEEDS.items():
        rows = {round(r["cmd"], 4): r for r in sweep["results"]["nominal"][gait]}
        out[gait] = [{"cmd": v, "mean_speed": rows[v]["mean_speed"], "cot": rows[v]["cot"],
                      "fell": bool(rows[v]["fell"])} for v in speeds]  # fmt: skip
    return out


def check_sim2sim(name: str, seconds: float = 8.0, sweep: dict | None = None) -> dict[str, Any]:
    """MJX rollouts of the variant (from its nominal ``sweep`` when given: the same 8 s
    rollouts) against native MuJoCo at the variant's and the reference settings (fixed
    gaits, nominal model)."""
    with tempfile.TemporaryDirectory() as tmp:
        if sweep is not None and "nominal" in sweep.get("results", {}):
            mjx_rows = _from_sweep(sweep)
        else:
            mjx_rows = _mjx(seconds)
        bundle = _bundle(pathlib.Path(tmp))
        native_own = _native(bundle, seconds)
    saved = constants.ROBOT_XML, constants.SCENE_XML
    with use_variant(REFERENCE), tempfile.TemporaryDirectory() as tmp:
        bundle_c = _bundle(pathlib.Path(tmp))
        # The runtime steps its low level at the bundle's physics_dt: with another
        # timestep the reference runs at its own 2 ms.
        native_committed = _native(bundle_c, seconds)
    assert (constants.ROBOT_XML, constants.SCENE_XML) == saved
    rows = []
    for gait in SIM2SIM_SPEEDS:
        for m, o, c in zip(mjx_rows[gait], native_own[gait], native_committed[gait], strict=True):
            rows.append({
                "gait": gait, "cmd": m["cmd"],
                "mjx_speed": m["mean_speed"], "native_speed": o["mean_speed"],
                "native_committed_speed": c["mean_speed"],
                "mjx_cot": m["cot"], "native_cot": o["cot"], "native_committed_cot": c["cot"],
                "fell": [m["fell"], o["fell"], c["fell"]],
                "speed_vs_native": _rel(m["mean_speed"], o["mean_speed"]),
                "speed_vs_native_committed": _rel(m["mean_speed"], c["mean_speed"]),
                "cot_vs_native": _rel(m["cot"], o["cot"]),
                "cot_vs_native_committed": _rel(m["cot"], c["cot"]),
            })  # fmt: skip
    worst = {
        k: max((abs(r[k]) for r in rows if r[k] is not None), default=None)
        for k in ("speed_vs_native", "speed_vs_native_committed", "cot_vs_native",
                  "cot_vs_native_committed")
    }  # fmt: skip
    return {"rows": rows, "worst_abs": worst}


def check_native(seconds: float = 8.0) -> dict[str, Any]:
    """Native MuJoCo only (the NumPy runtime driving the fixed gaits, nominal model): the
    variant's settings against the reference (``before``). Since the MJX env agrees with native
    MuJoCo at the same settings (``sim2sim``), this is what the setting changes in what
    the robot does, at a fraction of an MJX sweep's cost."""
    with tempfile.TemporaryDirectory() as tmp:
        own = _native(_bundle(pathlib.Path(tmp)), seconds)
    with use_variant(REFERENCE), tempfile.TemporaryDirectory() as tmp:
        ref = _native(_bundle(pathlib.Path(tmp)), seconds)
    rows = []
    for gait in SIM2SIM_SPEEDS:
        for o, c in zip(own[gait], ref[gait], strict=True):
            rows.append({
                "gait": gait, "cmd": o["cmd"], "speed": o["mean_speed"],
                "committed_speed": c["mean_speed"], "cot": o["cot"], "committed_cot": c["cot"],
                "fell": [o["fell"], c["fell"]],
                "speed_rel": _rel(o["mean_speed"], c["mean_speed"]),
                "cot_rel": _rel(o["cot"], c["cot"]),
            })  # fmt: skip
    worst = {
        k: max((abs(r[k]) for r in rows if r[k] is not None), default=None)
        for k in ("speed_rel", "cot_rel")
    }
    return {"rows": rows, "worst_abs": worst, "falls": sum(r["fell"][0] for r in rows)}


def check_smc() -> dict[str, Any]:
    from eval import joint_tracking as jt

    out = {}
    for name, scn in jt.scenarios().items():
        noisy, clean = jt.compare(scn), jt.compare(scn, noise=(0.0, 0.0))
        out[name] = {
            "noisy_rms_deg": {k: float(v["rms"]) * 57.29577951308232 for k, v in noisy.items()},
            "clean_rms_deg": {k: float(v["rms"]) * 57.29577951308232 for k, v in clean.items()},
            "smc_beats_pd_noisy": bool(noisy["smc"]["rms"] < noisy["pd"]["rms"]),
        }
    return out


def format_interleaved(res: dict[str, Any]) -> str:
    """Markdown rows of an interleaved run."""
    lines = [
        "| variant | env step/s | physics step/s | robot-s/s | vs first |"
        + (" vs Go1 |" if "go1" in res["variants"] else ""),
        "|---|---:|---:|---:|---:|" + ("---:|" if "go1" in res["variants"] else ""),
    ]
    for name, v in res["variants"].items():
        row = (
            f"| {name} | {v['env_steps_per_s']:.4g} | {v['physics_steps_per_s']:.4g} "
            f"| {v['robot_seconds_per_s']:.4g} | {v.get('robot_seconds_vs_first', 1.0):.2f} |"
        )
        if "vs_go1" in v:
            row += f" {v['vs_go1']:.2f} |"
        lines.append(row)
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    p = argparse.ArgumentParser(
        prog="python -m benchmarks.physics_settings", description=__doc__.split("\n")[0]
    )
    p.add_argument("--variants", default="before", help=f"comma list of {sorted(VARIANTS)}")
    p.add_argument(
        "--checks", default="throughput", help="comma list: throughput,sweep,sim2sim,smc"
    )
    p.add_argument("--batch-sizes", default="32")
    p.add_argument("--steps", type=int, default=100, help="timed env steps per batch size")
    p.add_argument("--no-bare", action="store_true", help="throughput: env rows only")
    p.add_argument("--sweep-modes", default="nominal,randomized")
    p.add_argument("--json", help="results (updated after every check)")
    p.add_argument("--rounds", type=int, default=5, help="interleaved: timing rounds")
    p.add_argument("--calls", type=int, default=3, help="interleaved: calls per round")
    p.add_argument("--unroll", type=int, default=20, help="interleaved: env steps per call")
    p.add_argument("--go1", action="store_true", help="interleaved: Playground's Go1 too")
    args = p.parse_args(argv)
    names = [v.strip() for v in args.variants.split(",") if v.strip()]
    unknown = [n for n in names if n not in VARIANTS]
    if unknown:
        p.error(f"unknown variants {unknown}; known: {sorted(VARIANTS)}")
    result: dict[str, Any] = {"variants": {}}
    if args.json and pathlib.Path(args.json).exists():
        result = json.loads(pathlib.Path(args.json).read_text())
    if args.checks == "interleaved":
        from benchmarks import env_throughput as et

        for b in (int(x) for x in args.batch_sizes.split(",")):
            res = interleaved_throughput(names, b, args.rounds, args.calls, args.unroll, args.go1)
            res["machine"] = et.machine_info()
            res["options"] = {n: option_block(n) for n in names}
            result.setdefault("interleaved", {})[str(b)] = res
            if args.json:
                pathlib.Path(args.json).write_text(json.dumps(result, indent=1, default=str))
            print(format_interleaved(res), flush=True)
        return result
    for name in names:
        entry = result["variants"].setdefault(name, {})
        entry["option"] = option_block(name)
        entry["edits"] = EDITS.get(name, ())
        for check in args.checks.split(","):
            t0 = time.time()
            print(f"== {name}: {check}", flush=True)
            with use_variant(name):
                if check == "throughput":
                    sizes = [int(b) for b in args.batch_sizes.split(",")]
                    entry["throughput"] = check_throughput(sizes, args.steps, not args.no_bare)
                elif check == "sweep":
                    entry["sweep"] = check_sweep(args.sweep_modes.split(","))
                elif check == "sim2sim":
                    entry["sim2sim"] = check_sim2sim(name, sweep=entry.get("sweep"))
                elif check == "native":
                    entry["native"] = check_native()
                elif check == "smc":
                    entry["smc"] = check_smc()
                else:
                    p.error(f"unknown check {check!r}")
            entry.setdefault("wall_s", {})[check] = time.time() - t0
            print(f"== {name}: {check} done in {time.time() - t0:.0f} s", flush=True)
            if args.json:
                pathlib.Path(args.json).write_text(json.dumps(result, indent=1, default=str))
    return result


if __name__ == "__main__":
    main()
