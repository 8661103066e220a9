"""Export a run's deterministic policy for deployment (ONNX + NumPy bundle).

    python -m train.export RUN_DIR [--onnx PATH] [--npz PATH] [--step N] [--check N]

Defaults: RUN_DIR/export/policy.onnx and RUN_DIR/export/policy.npz. After writing,
both are checked against ``vkhex.learn.policy.load_policy`` on N random observations
(--check 0 skips it). See docs/deploy.md.

A checkpoint with a bad digest or non-finite params is never exported (vkhex.learn.checkpoint);
when no step passes, or ONNX is asked for without the ``export`` extra installed, it
exits 1 with one line on stderr and writes nothing.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
from collections.abc import Sequence

from vkhex.learn import export

_PROG = "python -m train.export"
INSTALL_HINT = "pip install -e '.[export]'"


def _fail(message: str) -> None:
    print(f"{_PROG}: error: {message}", file=sys.stderr, flush=True)
    raise SystemExit(1)


def _check_onnx() -> None:
    """Exits with the install hint unless onnx and onnxruntime import."""
    for name in ("onnx", "onnxruntime"):
        try:
            __import__(name)
        except ImportError:
            _fail(
                f"ONNX export needs the {name} package: {INSTALL_HINT} "
                "(or --no-onnx for the NumPy bundle only)"
            )


def main(argv: Sequence[str] | None = None) -> dict:
    p = argparse.ArgumentParser(prog=_PROG, description=__doc__.splitlines()[0])
    p.add_argument("run_dir", type=pathlib.Path)
    p.add_argument("--onnx", type=pathlib.Path, help="default RUN_DIR/export/policy.onnx")
    p.add_argument("--npz", type=pathlib.Path, help="default RUN_DIR/export/policy.npz")
    p.add_argument("--no-onnx", action="store_true", help="write the NumPy bundle only")
    p.add_argument("--step", type=int, help="checkpoint step (default newest readable)")
    p.add_argument("--check", type=int, default=4096, help="parity observations (0: skip)")
    args = p.parse_args(argv)
    if not args.no_onnx:
        _check_onnx()
    if not (args.run_dir / "config.json").exists():
        _fail(f"{args.run_dir}: no config.json, not a vkhex run directory")

    from vkhex.learn import checkpoint as ckpt

    try:
        bundle = export.make_bundle(args.run_dir, args.step)
    except ckpt.CheckpointError as e:
        _fail(str(e))
    npz = export.write_npz(bundle, args.npz or args.run_dir / "export" / "policy.npz")
    onnx_path = None
    if not args.no_onnx:
        onnx_path = export.write_onnx(bundle, args.onnx or args.run_dir / "export" / "policy.onnx")
    print(f"wrote {npz}" + (f" and {onnx_path}" if onnx_path else ""), flush=True)
    result = {"npz": str(npz), "onnx": str(onnx_path) if onnx_path else None}
    if args.check > 0:
        diffs = export.parity(args.run_dir, bundle, onnx_path, num=args.check)
        print("max |action - load_policy(obs)|: " + json.dumps(diffs), flush=True)
        result["parity"] = diffs
    return result


if __name__ == "__main__":
    main()
