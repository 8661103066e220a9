"""The persistent compilation cache (where, off switches, a real hit) and the compile watch
that names what is compiling."""

from __future__ import annotations

import io
import pathlib
import subprocess
import sys

import pytest

from vkhex import compile_cache
from vkhex.learn import compiles, experiment, progress

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_where_the_cache_lives():
    home = {"HOME": "/h"}
    assert compile_cache.resolve({}) == compile_cache.default_dir()
    assert compile_cache.resolve({"XDG_CACHE_HOME": "/x", **home}) is not None
    assert compile_cache.resolve({compile_cache.ENV: "/c"}) == pathlib.Path("/c")
    for off in ("off", "0", "none", "False", ""):
        assert compile_cache.resolve({compile_cache.ENV: off}) is None
    # JAX's own setting is kept unless vkhex's says otherwise.
    assert compile_cache.resolve({"JAX_COMPILATION_CACHE_DIR": "/j"}) == pathlib.Path("/j")
    mine = {"JAX_COMPILATION_CACHE_DIR": "/j", compile_cache.ENV: "/c"}
    assert compile_cache.resolve(mine) == pathlib.Path("/c")


def test_default_dir_follows_xdg(monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", "/somewhere")
    assert compile_cache.default_dir() == pathlib.Path("/somewhere/vkhex/jax")
    monkeypatch.delenv("XDG_CACHE_HOME")
    assert compile_cache.default_dir() == pathlib.Path.home() / ".cache" / "vkhex" / "jax"


def test_the_suite_does_not_use_the_users_cache():
    current = compile_cache.current()
    assert current is None or not str(current).startswith(str(compile_cache.default_dir()))


def test_trainers_take_no_compile_cache():
    assert experiment.parse_args("ppo", []).compile_cache is True
    assert experiment.parse_args("ppo", ["--no_compile_cache"]).compile_cache is False
    assert experiment.parse_args("sac", ["--no-compile-cache"]).compile_cache is False


def test_import_sets_jax_env_without_importing_jax(tmp_path):
    code = (
        "import os, sys, vkhex\n"
        "print(os.environ.get('JAX_COMPILATION_CACHE_DIR'), 'jax' in sys.modules)"
    )
    env = {"PATH": "/usr/bin:/bin", "HOME": str(tmp_path), "PYTHONPATH": str(ROOT)}
    run = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, env=env
    )
    assert run.stdout.split() == [str(tmp_path / ".cache" / "vkhex" / "jax"), "False"]
    off = {**env, compile_cache.ENV: "off", "JAX_COMPILATION_CACHE_DIR": "/j"}
    run = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, env=off
    )
    assert run.stdout.split() == ["None", "False"]


def test_import_picks_the_cpu_loop_emitters_unless_the_user_chose(tmp_path):
    """``import vkhex`` adds XLA:CPU's loop-emitter flag to XLA_FLAGS (faster compiles,
    benchmarks/README.md "Compile flags"), keeping the user's flags, and leaves a user's own
    setting of that flag alone; only with the jaxlib series that accepts the flag (the
    pinned one), since XLA aborts on flags it does not know; and the process that imports
    vkhex then runs a JAX computation (XLA accepted the flags)."""
    from importlib import metadata

    import vkhex

    assert vkhex._jaxlib_series() in vkhex.CPU_COMPILE_FLAG_JAXLIB
    pinned = metadata.version("jaxlib").split(".")[:2]
    assert vkhex._jaxlib_series() == tuple(int(x) for x in pinned)

    code = (
        "import os, vkhex\nflags = os.environ.get('XLA_FLAGS')\n"
        "import jax.numpy as jp\nassert float(jp.ones(2).sum()) == 2.0\nprint(flags)"
    )
    env = {"PATH": "/usr/bin:/bin", "HOME": str(tmp_path), "PYTHONPATH": str(ROOT)}
    got = {}
    for name, flags in {
        "none": None,
        "other": "--xla_dump_to=/d",
        "own": "--xla_cpu_use_fusion_emitters=true",
    }.items():
        e = env if flags is None else {**env, "XLA_FLAGS": flags}
        run = subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, env=e
        )
        got[name] = run.stdout.strip()
    assert got["none"] == vkhex.CPU_COMPILE_FLAG == "--xla_cpu_use_fusion_emitters=false"
    assert got["other"] == f"--xla_dump_to=/d {vkhex.CPU_COMPILE_FLAG}"
    assert got["own"] == "--xla_cpu_use_fusion_emitters=true"
    # A jaxlib series the flag is not known to (0.11.2 refuses it): XLA_FLAGS untouched.
    newer = (
        "import importlib.metadata as m\nreal = m.version\n"
        "m.version = lambda n: '0.11.2' if n == 'jaxlib' else real(n)\n"
        "import os, vkhex\nprint(os.environ.get('XLA_FLAGS'))"
    )
    run = subprocess.run(
        [sys.executable, "-c", newer], capture_output=True, text=True, timeout=60, env=env
    )
    assert run.stdout.strip() == "None", run.stderr


def _heavy(x):
    import jax.numpy as jp

    for _ in range(40):
        x = jp.tanh(x @ x.T) + jp.sin(x)
    return x


@pytest.fixture
def write_every_compile(monkeypatch):
    """No minimum compile time for a cache entry, however the session set it (``import
    vkhex`` sets JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS, which ``configure`` keeps):
    ``_heavy``'s XLA compile takes about 0.1 s, the minimum vkhex sets."""
    import jax

    monkeypatch.setattr(compile_cache, "MIN_COMPILE_SECONDS", 0.0)
    old = jax.config.jax_persistent_cache_min_compile_time_secs
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    yield
    jax.config.update("jax_persistent_cache_min_compile_time_secs", old)


def test_a_second_compile_loads_from_the_cache_and_the_watch_names_it(
    tmp_path, write_every_compile
):
    import jax
    import jax.numpy as jp

    before = compile_cache.current()
    try:
        compile_cache.configure(tmp_path / "cache")
        seen: list[str | None] = []
        log = tmp_path / "compiles.jsonl"
        watch = compiles.CompileWatch(on_change=seen.append, log_path=log).start()
        x = jp.ones((8, 8))
        jax.jit(_heavy)(x).block_until_ready()
        jax.clear_caches()  # drop the in-memory executables: the second call recompiles
        jax.jit(_heavy)(x).block_until_ready()
        watch.stop()
    finally:
        compile_cache.configure(before)
    heavy = [c for c in watch.done if c.name == "jit(_heavy)"]
    assert [c.cached for c in heavy] == [False, True], watch.done
    assert any(list((tmp_path / "cache").glob("jit__heavy-*")))
    assert "XLA jit(_heavy)" in seen and "tracing _heavy" in seen and seen[-1] is None
    assert "jit(_heavy)" in log.read_text() and '"cached": true' in log.read_text()
    assert "cached)" in compiles.describe(heavy[1])
    assert watch.summary()["cached"] >= 1


def test_host_callbacks_are_not_cached(tmp_path, write_every_compile):
    """JAX 0.10.2 writes no entry for a function with a host callback: such a function
    compiles every time (why the off-policy chunk reports progress between its parts)."""
    import jax
    import jax.numpy as jp

    def with_callback(x):
        jax.debug.callback(lambda v: None, x[0, 0])
        return _heavy(x)

    before = compile_cache.current()
    try:
        compile_cache.configure(tmp_path / "cache")
        jax.jit(with_callback)(jp.ones((8, 8))).block_until_ready()
    finally:
        compile_cache.configure(before)
    assert not list((tmp_path / "cache").glob("jit_with_callback-*"))


def test_the_off_policy_training_chunk_is_cached(tmp_path, write_every_compile):
    """With live progress on (as the trainers run it), the SAC / TD3 / DDPG chunk holds no
    host callback, so a second start loads it."""
    from toy_env import PointMass

    from vkhex.learn.agents import make_config, offpolicy

    cfg = make_config(
        "paper",
        "sac",
        num_envs=4,
        num_timesteps=16,
        eval_every=16,
        num_eval_envs=0,
        episode_length=10,
        batch_size=8,
        buffer_size=64,
        learning_starts=0,
        actor_hidden_sizes=(8,),
        critic_hidden_sizes=(8,),
    )
    before = compile_cache.current()
    try:
        compile_cache.configure(tmp_path / "cache")
        ticks = []
        offpolicy.train(PointMass(), cfg, on_step=ticks.append, on_steps_per_chunk=2)
    finally:
        compile_cache.configure(before)
    assert ticks == [8, 16]
    assert list((tmp_path / "cache").glob("jit_train_chunk-*"))


def test_progress_shows_what_compiles():
    line = progress.format_line(
        "ppo", 0, 100, 120, stage="compiling ...", stage_seconds=12.0, detail="XLA jit(f)"
    )
    assert "compiling ... 12 s: XLA jit(f)" in line
    stream = io.StringIO()
    p = progress.Progress(100, "ppo", stream=stream)
    p.stage("compiling ...")
    p.detail("lowering jit(training_epoch)")
    assert "lowering jit(training_epoch)" in p.line(120)
    p.note("compiled jit(training_epoch) 20.0 s")
    p.tick(10)
    assert p.stage_detail is None and "lowering" not in p.line(120)
    p.close()
    assert "compiled jit(training_epoch) 20.0 s" in stream.getvalue()


@pytest.mark.parametrize(
    "raw, short", [("jit_f", "jit(f)"), ("pmap_g", "pmap(g)"), ("h", "h"), ("jit(f)", "jit(f)")]
)
def test_short_names(raw, short):
    assert compiles._short(raw) == short
