"""Start-up time of a trainer: process start to its first training step, cold and warm cache.

    python -m benchmarks.startup [--algorithm ppo] [--runs cold,warm] [--json PATH]
        [-- TRAINER FLAGS ...]

Each run starts ``python -m train.<algorithm> --out TMP [TRAINER FLAGS]`` (default: no
flags, the preset a plain ``python -m train.<algorithm>`` picks) as a subprocess with
``VKHEX_COMPILE_CACHE`` pointing at one fresh directory for the whole benchmark and
``VKHEX_COMPILE_LOG`` at a per-run file, in which the trainer writes one JSON line per
compile phase (``vkhex.learn.compiles``). The first run ("cold") finds the directory
empty; each later one ("warm") finds what the runs before it wrote; "off" runs with
``--no_compile_cache``. A run is stopped (SIGKILL of its process group) as soon as the
training function has been compiled (PPO: Brax's ``training_epoch``; SAC / TD3 / DDPG:
``train_chunk``), so what is measured is

* **first step s**: from the subprocess's start to the end of the training function's
  compile, after which its first call, the first training step, runs. Python and library
  imports, env construction, every earlier compile (reset, the step-0 evaluation) and the
  step-0 evaluation itself are inside it.
* per compiled function: trace / lower / XLA seconds and whether XLA's part came from the
  persistent cache; and the sums. Tracing and lowering are never cached.

The JSON also records the machine (CPU model and count, load average before and after)
and the cache directory's size after each run.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from typing import Any

# The training function's compile, as (name, which of the XLA compiles of that name): Brax's
# PPO pmaps both the training envs' reset and its training epoch, each compiled as "_fun",
# the reset first (the evaluation envs' "reset" and the step-0 evaluation's
# "generate_eval_unroll", in the presets that evaluate, compile between the two); the
# off-policy chunk is "train_chunk".
TRAIN_FN = {
    "ppo": ("_fun", 2),
    "sac": ("train_chunk", 1),
    "td3": ("train_chunk", 1),
    "ddpg": ("train_chunk", 1),
}
ROOT = pathlib.Path(__file__).resolve().parents[1]


def _dir_size(path: pathlib.Path) -> tuple[int, int]:
    files = [p for p in path.rglob("*") if p.is_file()]
    return len(files), sum(p.stat().st_size for p in files)


def _read_log(path: pathlib.Path) -> list[dict[str, Any]]:
    if not path.exists():
        return []
    rows = []
    for line in path.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return rows


def _functions(rows: list[dict[str, Any]], t0: float) -> list[dict[str, Any]]:
    """One entry per compiled function, in order of their XLA phase's end."""
    out, pending = [], {}
    for r in rows:
        key = r["fun"].split("(", 1)[-1].rstrip(")")
        f = pending.setdefault(key, {"fun": r["fun"], "trace_s": 0.0, "lower_s": 0.0, "xla_s": 0.0})
        f[f"{r['phase']}_s"] += r["seconds"]
        if r["phase"] != "trace":
            f["fun"] = r["fun"]
        if r["phase"] == "xla":
            f["cached"] = bool(r.get("cached"))
            f["done_at_s"] = r["t"] - t0
            out.append(pending.pop(key))
    return out


def _training_compiled(rows: list[dict[str, Any]], target: tuple) -> list[dict[str, Any]]:
    """The XLA rows of the training function (see TRAIN_FN), in order."""
    name, nth = target
    xla = [
        r for r in rows if r["phase"] == "xla" and r["fun"].split("(", 1)[-1].rstrip(")") == name
    ]
    return xla[nth - 1 :]


def run_once(
    algorithm: str,
    mode: str,
    cache_dir: pathlib.Path,
    work: pathlib.Path,
    flags: Sequence[str],
    timeout: float,
) -> dict[str, Any]:
    log = work / f"{mode}-{time.time_ns()}.jsonl"
    out_dir = work / f"run-{time.time_ns()}"
    env = {**os.environ, "VKHEX_COMPILE_CACHE": str(cache_dir), "VKHEX_COMPILE_LOG": str(log)}
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    cmd = [sys.executable, "-m", f"train.{algorithm}", "--out", str(out_dir), *flags]
    if mode == "off":
        cmd.append("--no_compile_cache")
    target = TRAIN_FN[algorithm]
    load_before = os.getloadavg()
    t0 = time.time()
    proc = subprocess.Popen(
        cmd,
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    first_step, status = None, "timeout"
    try:
        while time.time() - t0 < timeout:
            done = _training_compiled(_read_log(log), target)
            if done:
                first_step, status = done[0]["t"] - t0, "ok"
                break
            if proc.poll() is not None:
                status = f"exited {proc.returncode}"
                break
            time.sleep(0.2)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        output = proc.communicate()[0]
    functions = _functions(_read_log(log), t0)
    n_files, n_bytes = _dir_size(cache_dir) if cache_dir.exists() else (0, 0)
    return {
        "mode": mode,
        "status": status,
        "first_step_s": first_step,
        "command": cmd[1:],
        "functions": functions,
        "totals": {
            "functions": len(functions),
            "cached": sum(f["cached"] for f in functions),
            **{k: sum(f[k] for f in functions) for k in ("trace_s", "lower_s", "xla_s")},
        },
        "cache_after": {"files": n_files, "bytes": n_bytes},
        "loadavg_before": list(load_before),
        "loadavg_after": list(os.getloadavg()),
        "output_tail": output[-3000:],
    }


def machine_info() -> dict[str, Any]:
    """CPU, and the JAX device as a fresh interpreter sees it (asked in a subprocess, so
    this process never holds the GPU the trainers need)."""
    cpu_model = platform.processor()
    try:
        with open("/proc/cpuinfo") as f:
            names = [ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")]
        cpu_model = names[0] if names else cpu_model
    except OSError:
        pass
    code = (
        "import json, jax; d = jax.devices()[0]; "
        "print(json.dumps([jax.default_backend(), d.device_kind, jax.__version__]))"
    )
    try:
        out = subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, timeout=300
        )
        backend, kind, version = json.loads(out.stdout.strip().splitlines()[-1])
    except (subprocess.SubprocessError, ValueError, IndexError):
        backend = kind = version = None
    return {
        "platform": backend,
        "device_kind": kind,
        "jax": version,
        "python": sys.version.split()[0],
        "cpu_model": cpu_model,
        "cpu_count": os.cpu_count(),
    }


def summary_line(r: dict[str, Any]) -> str:
    t = r["totals"]
    step = "-" if r["first_step_s"] is None else f"{r['first_step_s']:.1f} s"
    return (
        f"{r['mode']:>5}: first step {step}  ({t['functions']} functions, {t['cached']} from "
        f"cache; trace {t['trace_s']:.1f} s, lower {t['lower_s']:.1f} s, XLA {t['xla_s']:.1f} s) "
        f"[{r['status']}]"
    )


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    argv = list(sys.argv[1:] if argv is None else argv)
    flags: list[str] = []
    if "--" in argv:
        i = argv.index("--")
        argv, flags = argv[:i], argv[i + 1 :]
    p = argparse.ArgumentParser(
        prog="python -m benchmarks.startup", description=__doc__.split("\n")[0]
    )
    p.add_argument("--algorithm", default="ppo", choices=sorted(TRAIN_FN))
    p.add_argument("--runs", default="cold,warm", help="comma list of cold / warm / off")
    p.add_argument("--timeout", type=float, default=900.0, help="s per run")
    p.add_argument("--cache-dir", help="use (and keep) this cache directory; default a fresh one")
    p.add_argument("--json")
    args = p.parse_args(argv)
    work = pathlib.Path(tempfile.mkdtemp(prefix="vkhex-startup-"))
    cache_dir = pathlib.Path(args.cache_dir) if args.cache_dir else work / "cache"
    result: dict[str, Any] = {
        "machine": None,  # filled in after the runs (a JAX process of its own)
        "algorithm": args.algorithm,
        "trainer_flags": flags,
        "training_function": TRAIN_FN[args.algorithm][0],
        "runs": [],
    }
    for mode in args.runs.split(","):
        r = run_once(args.algorithm, mode.strip(), cache_dir, work, flags, args.timeout)
        result["runs"].append(r)
        print(summary_line(r), flush=True)
        if r["status"] != "ok":
            print(r["output_tail"], flush=True)
        if args.json:
            pathlib.Path(args.json).write_text(json.dumps(result, indent=2))
    result["machine"] = machine_info()
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    main()
