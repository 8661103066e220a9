"""Offscreen video of recorded rollouts with MuJoCo's ``mujoco.Renderer``.

Not imported by the env or the training path: only eval scripts and tests load it.

GL backend. MuJoCo picks its OpenGL platform from ``MUJOCO_GL`` when
``mujoco`` is first imported (``mujoco.rendering.classic.gl_context``). On a
headless Linux box this module defaults it to ``egl`` when the user has not set
it: with no GPU that is Mesa's software EGL (llvmpipe; Debian packages
``libegl1 libegl-mesa0 libgl1-mesa-dri``), with an NVIDIA driver it is the GPU's
EGL. If ``mujoco`` was already imported with the unset default (GLFW, which
needs a display), the GL-context module is reloaded so the choice takes effect;
that is safe because no GL context exists yet. ``MUJOCO_GL=osmesa`` (package
``libosmesa6``) also works but is slower to set up; set it yourself to use it.
A user-set ``MUJOCO_GL`` is never overridden. Writing mp4 needs ``ffmpeg`` on
PATH (mediapy calls it).
"""

from __future__ import annotations

import importlib
import os
import sys

if "MUJOCO_GL" not in os.environ and sys.platform.startswith("linux"):
    os.environ["MUJOCO_GL"] = "egl"
    _gl = sys.modules.get("mujoco.rendering.classic.gl_context")
    if _gl is not None and getattr(_gl, "_MUJOCO_GL", "egl") != "egl":
        importlib.reload(_gl)

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

DEFAULT_FPS = 50.0
DEFAULT_CAMERA = "track"


def frame_stride(dt: float, fps: float) -> int:
    """Every how many recorded steps (dt s apart) one frame is taken for ~fps."""
    return max(1, int(round(1.0 / (dt * fps))))


def render_frames(
    mj_model: mujoco.MjModel,
    qpos: np.ndarray,
    *,
    camera: str = DEFAULT_CAMERA,
    height: int = 360,
    width: int = 480,
) -> np.ndarray:
    """Renders one frame per row of qpos.

    qpos: [F, nq] generalized positions (MuJoCo order). The model's geometry is
    not randomized (Table 3 touches only masses, inertia, torque and friction), so
    the nominal model renders any rollout exactly. Returns [F, height, width, 3]
    uint8 RGB. Raises ValueError for an unknown camera.
    """
    qpos = np.asarray(qpos, dtype=np.float64)
    if qpos.ndim != 2 or qpos.shape[1] != mj_model.nq:
        raise ValueError(f"qpos must be [F, {mj_model.nq}], got {qpos.shape}")
    if mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_CAMERA, camera) < 0:
        raise ValueError(f"no camera {camera!r} in the model")
    data = mujoco.MjData(mj_model)
    frames = np.empty((len(qpos), height, width, 3), np.uint8)
    renderer = mujoco.Renderer(mj_model, height=height, width=width)
    try:
        for i, q in enumerate(qpos):
            data.qpos[:] = q
            mujoco.mj_forward(mj_model, data)
            renderer.update_scene(data, camera=camera)
            frames[i] = renderer.render()
    finally:
        # Explicit close: a context left to the garbage collector at interpreter
        # exit makes the OSMesa backend raise.
        renderer.close()
    return frames


def render_rollout(
    mj_model: mujoco.MjModel,
    qpos: np.ndarray,
    dt: float,
    *,
    fps: float = DEFAULT_FPS,
    max_frames: int | None = None,
    **kwargs,
) -> tuple[np.ndarray, float]:
    """Frames of one recorded rollout, subsampled to ~fps.

    qpos: [T, nq] one state per step, dt s apart. max_frames caps the count.
    kwargs go to ``render_frames``. Returns (frames [F, H, W, 3] uint8, the
    exact frame rate 1 / (dt * stride) in Hz).
    """
    stride = frame_stride(dt, fps)
    picked = np.asarray(qpos)[::stride]
    if max_frames is not None:
        picked = picked[:max_frames]
    return render_frames(mj_model, picked, **kwargs), 1.0 / (dt * stride)


def write_video(path: str | os.PathLike, frames: np.ndarray, fps: float) -> None:
    """Writes frames [F, H, W, 3] uint8 as H.264 mp4 via mediapy (needs ffmpeg)."""
    import mediapy

    mediapy.write_video(str(path), frames, fps=fps)
