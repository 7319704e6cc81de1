"""Rendering a run's environment to RGB frames, headless: the OpenGL backend, and the env
made with ``render_mode = "rgb_array"``.

MuJoCo renders off-screen through EGL (a GPU or Mesa's software EGL) or OSMesa;
:func:`gl_backend` picks the first that can make a context here (``MUJOCO_GL`` when the
user set it) and sets ``MUJOCO_GL`` so that gymnasium's and dm_control's renderers use it.
``bges/Multigoal-v0`` is not MuJoCo: it draws its plane, goals and point itself
(:meth:`bges.envs.multigoal.MultigoalEnv.render`), and needs no backend.
"""

from __future__ import annotations

import os

import gymnasium as gym

from bges.envs.make import make_env

__all__ = ["BACKENDS", "RenderError", "gl_backend", "make_render_env", "needs_gl"]

#: the headless OpenGL backends MuJoCo renders with, in the order they are tried
BACKENDS = ("egl", "osmesa")
_OFF = ("", "disable", "disabled", "off", "false", "0")


class RenderError(RuntimeError):
    """The environment cannot be rendered here (one line, naming why)."""


def needs_gl(env_id: str) -> bool:
    """Whether ``env_id`` renders through MuJoCo's OpenGL (every env but Multigoal)."""
    return "Multigoal" not in env_id


def _try(backend: str) -> str | None:
    """None if ``backend`` makes an OpenGL context here, else why not."""
    try:
        if backend == "egl":
            from mujoco.egl import GLContext
        else:
            os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
            from mujoco.osmesa import GLContext
        context = GLContext(8, 8)
        context.make_current()
        context.free()
    except Exception as err:  # noqa: BLE001  (any failure means: not this backend)
        return f"{type(err).__name__}: {err}".splitlines()[0][:120]
    return None


def gl_backend() -> str:
    """The OpenGL backend frames are rendered with: ``MUJOCO_GL`` if set to one, else the
    first of :data:`BACKENDS` that works (then written to ``MUJOCO_GL``). Raises RenderError
    when none does."""
    chosen = os.environ.get("MUJOCO_GL", "").strip().lower()
    if chosen in BACKENDS:  # the user's choice, which must work
        why = _try(chosen)
        if why is not None:
            raise RenderError(f"MUJOCO_GL={chosen} cannot render here ({why}); unset it to try "
                              f"{' and '.join(BACKENDS)}")  # fmt: skip
        return chosen
    if chosen not in _OFF:  # e.g. glfw, with a display
        return chosen
    failures = []
    for backend in BACKENDS:
        why = _try(backend)
        if why is None:
            os.environ["MUJOCO_GL"] = backend
            return backend
        failures.append(f"{backend}: {why}")
    raise RenderError(
        "no headless OpenGL backend to render with (" + "; ".join(failures) + "); install "
        "EGL (Debian: libegl1) or OSMesa (libosmesa6), or set MUJOCO_GL"
    )


def make_render_env(
    env_id: str, horizon: int, env_kwargs: dict | None, size: tuple[int, int]
) -> gym.Env:
    """The run's env (:func:`bges.envs.make.make_env`) rendering ``(height, width)`` RGB
    frames: MuJoCo envs through their default camera (for Point and Quadruped the U-shaped
    wall and the goal), DeepMind Control through shimmy's renderer."""
    height, width = size
    kwargs = dict(env_kwargs or {})
    if needs_gl(env_id):
        gl_backend()
    if "dm_control/" in env_id:
        render = {"height": height, "width": width, **kwargs.pop("render_kwargs", {})}
        kwargs.update(render_mode="rgb_array", render_kwargs=render)
    elif needs_gl(env_id):
        kwargs.update(render_mode="rgb_array", width=width, height=height)
    else:
        kwargs.update(render_mode="rgb_array", size=size)
    env = make_env(env_id, horizon, kwargs)
    if env.render_mode != "rgb_array":
        raise RenderError(f"env {env_id!r} does not render RGB frames")
    return env
