"""Videos of a policy: its episodes rendered headless, each frame captioned with the
episode, the step and the return so far, encoded by imageio (``bges-eval --video``, and
``video_every`` during training).

MP4 goes through imageio's ffmpeg plugin (the ``imageio-ffmpeg`` wheel carries ffmpeg), GIF
through Pillow; both come with ``pip install 'bges[video]'``. Frames come from
:func:`bges.envs.render.make_render_env` (MuJoCo's EGL or OSMesa backend; Multigoal draws
itself). The rollout is the one ``bges-eval`` reports — the same env seeds, the same
deterministic policy — so a video's returns are its returns.
"""

from __future__ import annotations

import io
import os
from collections.abc import Callable
from pathlib import Path

import numpy as np

from bges.envs.render import RenderError, gl_backend, make_render_env, needs_gl

__all__ = [
    "SIZE", "SUFFIXES", "check_renders", "check_video_path", "encode_gif", "record",
    "require_encoder", "write_video",
]  # fmt: skip

#: the frames' (height, width) in pixels
SIZE = (240, 320)
#: the file types a video is written as
SUFFIXES = (".mp4", ".gif")


def require_encoder(suffix: str) -> None:
    """RenderError (one line naming the extra) unless the encoder for ``suffix`` imports."""
    try:
        import imageio  # noqa: F401

        if suffix == ".mp4":
            import imageio_ffmpeg  # noqa: F401
        else:
            import PIL  # noqa: F401
    except ImportError as err:
        raise RenderError(
            f"writing a {suffix} video needs the video extra: pip install 'bges[video]' "
            f"({err.name} is missing)"
        ) from None


def check_video_path(path: Path, option: str = "--video") -> None:
    """RenderError (one line) unless ``path`` is a new ``.mp4`` / ``.gif`` file in an
    existing folder, whose encoder is installed. Nothing is created."""
    if path.suffix.lower() not in SUFFIXES:
        got = path.suffix or "no suffix"
        raise RenderError(f"{option} {path}: a video is {' or '.join(SUFFIXES)}, got {got!r}")
    if path.exists():
        raise RenderError(f"{option} {path} exists; not overwriting it")
    if not path.parent.is_dir():
        raise RenderError(f"{option} {path}: no folder {path.parent}")
    require_encoder(path.suffix.lower())


def caption(frame: np.ndarray, text: str) -> np.ndarray:
    """``frame`` (h, w, 3) uint8 with ``text`` on a dark strip along its top."""
    from PIL import Image, ImageDraw

    image = Image.fromarray(frame)
    draw = ImageDraw.Draw(image)
    draw.rectangle((0, 0, image.width, 14), fill=(20, 20, 20))
    draw.text((4, 2), text, fill=(255, 255, 255))
    return np.asarray(image)


def record(
    policy: Callable[[np.ndarray], np.ndarray],
    cfg,
    episodes: int,
    seed: int,
    label: str = "",
    size: tuple[int, int] = SIZE,
) -> tuple[list[np.ndarray], list[float], float]:
    """Roll ``policy`` (observation → action) out for ``episodes`` episodes of ``cfg.env``
    with env seeds ``seed``, ``seed + 1``, …, rendering the first observation and the one
    after every step. Returns (frames, each (h, w, 3) uint8 with its caption; the
    episodes' returns; the frame rate the env renders at)."""
    env = make_render_env(cfg.env, cfg.horizon, cfg.env_kwargs, size)
    frames, returns = [], []
    try:
        fps = float(env.metadata.get("render_fps") or 30)
        for episode in range(episodes):
            obs, _ = env.reset(seed=seed + episode)
            total, step, done = 0.0, 0, False
            head = f"{label}episode {episode + 1}/{episodes}"
            frames.append(caption(env.render(), f"{head}  step 0  return 0.0"))
            while not done:
                obs, reward, terminated, truncated, _ = env.step(policy(obs))
                total += float(reward)
                step += 1
                done = terminated or truncated
                frames.append(caption(env.render(), f"{head}  step {step}  return {total:.1f}"))
            returns.append(total)
    finally:
        env.close()
    return frames, returns, fps


def encode_gif(frames: list[np.ndarray], fps: float) -> bytes:
    """The frames as an animated GIF (what TensorBoard's image panel plays)."""
    import imageio.v3 as iio

    buffer = io.BytesIO()
    iio.imwrite(buffer, np.stack(frames), extension=".gif", duration=1000.0 / fps, loop=0)
    return buffer.getvalue()


def write_video(path: Path, frames: list[np.ndarray], fps: float) -> None:
    """Write ``frames`` to ``path`` (``.mp4``: H.264 by ffmpeg; ``.gif``), atomically: a
    reader never sees half a file."""
    import imageio.v3 as iio

    path = Path(path)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")  # ffmpeg picks the format by suffix
    try:
        if path.suffix.lower() == ".gif":
            tmp.write_bytes(encode_gif(frames, fps))
        else:
            # 16-pixel blocks: no resizing warning from ffmpeg at the default size
            iio.imwrite(tmp, np.stack(frames), extension=".mp4", fps=fps, codec="libx264",
                        macro_block_size=16)  # fmt: skip
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def check_renders(env_id: str) -> None:
    """RenderError (one line) unless ``env_id`` can be rendered here (an OpenGL backend for
    MuJoCo and DeepMind Control envs)."""
    if needs_gl(env_id):
        gl_backend()
