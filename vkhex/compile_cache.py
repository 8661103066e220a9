"""The persistent JAX compilation cache: on by default, in a user cache directory.

JAX can keep the XLA executables it compiles on disk and load them the next time the same
program is compiled (``jax_compilation_cache_dir``). vkhex turns that on for every process
that imports it, so a trainer, an evaluation or a benchmark started a second time with the
same shapes and settings skips XLA's compile (tracing and lowering to MLIR still run, they
are not cached). Where, in order:

1. ``VKHEX_COMPILE_CACHE``: a directory, or ``off`` (also ``0``, ``none``, ``false``, empty)
   for no persistent cache;
2. else a ``JAX_COMPILATION_CACHE_DIR`` the user set (JAX's own setting);
3. else ``$XDG_CACHE_HOME/vkhex/jax``, or ``~/.cache/vkhex/jax``.

The trainers' ``--no_compile_cache`` turns it off for one run (``configure(None)``).

What JAX 0.10.2 caches (read in ``jax/_src/compiler.py``, measured by timing on the CPU):
executables of every backend, CPU included, whose XLA compile took at least
``jax_persistent_cache_min_compile_time_secs`` (JAX's default 1 s; vkhex sets
``MIN_COMPILE_SECONDS`` unless the user set ``JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS``)
and that have **no host callback**: a function with ``jax.debug.callback`` / ``print``
inside is compiled every time (the off-policy trainers' chunk has none: their in-chunk
progress comes from calling it in parts). The key
covers the program, its shapes, the devices, the compile options and the jax / jaxlib
versions, so a changed model, batch size or library compiles afresh. The directory grows
without bound (JAX's size limit needs the ``filelock`` package, not a dependency): delete
it to reclaim the space. As JAX warns, a cache directory is trusted code: keep it where only
you can write (the trainers create it readable by its owner only).

Takes effect for compiles after ``install`` / ``configure``; ``import vkhex`` calls
``install``, which imports no JAX (it sets JAX's environment variables, which JAX reads when
it is imported) unless JAX is already imported, in which case it updates ``jax.config``.
"""

from __future__ import annotations

import os
import pathlib
import sys

ENV = "VKHEX_COMPILE_CACHE"
OFF = ("", "0", "off", "none", "false", "no")
# XLA compiles shorter than this are not written (JAX's default: 1 s). On the 2-core CPU
# the trainers' start-up compiles dozens of small functions (reset, eval helpers, Brax's
# wrappers) of 0.1-1 s each; below 0.1 s, loading an entry saves about as long as it costs.
MIN_COMPILE_SECONDS = 0.1


def default_dir() -> pathlib.Path:
    """``$XDG_CACHE_HOME/vkhex/jax``, or ``~/.cache/vkhex/jax``."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return pathlib.Path(base) / "vkhex" / "jax"


def resolve(environ: os._Environ | dict[str, str] | None = None) -> pathlib.Path | None:
    """The cache directory the environment asks for, or None for no cache (see module
    docstring for the order)."""
    env = os.environ if environ is None else environ
    value = env.get(ENV)
    if value is not None:
        return None if value.strip().lower() in OFF else pathlib.Path(value).expanduser()
    jax_dir = env.get("JAX_COMPILATION_CACHE_DIR")
    if jax_dir:
        return pathlib.Path(jax_dir).expanduser()
    return default_dir()


def _make(path: pathlib.Path) -> bool:
    try:
        path.mkdir(parents=True, exist_ok=True, mode=0o700)
    except OSError as e:
        print(
            f"vkhex: compilation cache {path} unusable ({e}); compiling without it", file=sys.stderr
        )
        return False
    return True


def install() -> pathlib.Path | None:
    """Turns the cache on as the environment asks (``import vkhex`` calls it). Returns the
    directory, or None when off."""
    path = resolve()
    # No directory is made here: a NumPy-only process (the robot runtime) imports vkhex
    # too; JAX makes it at its first cached compile, configure() (the trainers) at once.
    if "jax" in sys.modules:
        configure(path)
    elif path is not None:
        os.environ["JAX_COMPILATION_CACHE_DIR"] = str(path)
        os.environ.setdefault(
            "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", str(MIN_COMPILE_SECONDS)
        )
    else:
        os.environ.pop("JAX_COMPILATION_CACHE_DIR", None)
    return path


def configure(path: str | os.PathLike | None) -> pathlib.Path | None:
    """Points JAX's persistent cache at ``path`` (None: off) for the compiles that follow,
    in this process. Imports JAX."""
    import jax

    new = None if path is None else pathlib.Path(path)
    if new is not None and not _make(new):
        new = None
    old = jax.config.jax_compilation_cache_dir
    if (None if old is None else pathlib.Path(old)) != new:
        jax.config.update("jax_compilation_cache_dir", None if new is None else str(new))
        # JAX opens its cache once, at the first compile that consults it; start over so
        # that the new directory (or none) is what the next compile sees.
        from jax.experimental.compilation_cache import compilation_cache

        compilation_cache.reset_cache()
    if "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS" not in os.environ:
        jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_SECONDS)
    # Children (trainer subprocesses of a test, say) follow this process's choice.
    if new is None:
        os.environ[ENV] = "off"
    else:
        os.environ[ENV] = str(new)
    return new


def current() -> pathlib.Path | None:
    """The directory JAX's cache uses now (None: off). Imports JAX."""
    import jax

    path = jax.config.jax_compilation_cache_dir
    return None if path is None else pathlib.Path(path)
