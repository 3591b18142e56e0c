"""Headless video of an env's ``rgb_array`` frames, streamed to disk through imageio.

MP4 goes through imageio's ffmpeg plugin as H.264 in yuv420p (what ordinary players
open); frames are padded to even sizes, which yuv420p requires. Frames are written
one at a time, so memory does not grow with the number of steps. A ``.gif`` path uses
Pillow, which has to hold every frame until the file is closed: use MP4 for long runs.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Protocol

import imageio.v2 as iio
import numpy as np


class Policy(Protocol):
    """``policy(obs, info) -> action``; an optional ``reset(env)`` is called after ``env.reset``."""

    def __call__(self, obs: Any, info: dict) -> np.ndarray: ...


def even_frame(frame: np.ndarray) -> np.ndarray:
    """Pad an ``(H, W, 3)`` uint8 frame by edge replication to even H and W."""
    h, w = frame.shape[:2]
    ph, pw = h % 2, w % 2
    if ph or pw:
        frame = np.pad(frame, ((0, ph), (0, pw), (0, 0)), mode="edge")
    return frame


def _open_writer(path: Path, fps: float):
    if path.suffix.lower() == ".gif":
        return iio.get_writer(path, mode="I", duration=1000.0 / fps, loop=0)
    if path.suffix.lower() not in (".mp4", ".m4v", ".mov", ".mkv"):
        raise ValueError(f"video path must end in .mp4 (or .mov/.mkv) or .gif, got {path.name!r}")
    return iio.get_writer(path, format="FFMPEG", mode="I", fps=fps, codec="libx264",
                          pixelformat="yuv420p", macro_block_size=1, quality=7,
                          ffmpeg_log_level="error")


def record(env, policy: Policy | Callable, steps: int, path, fps: float | None = None, *,
           seed: int | None = None, progress: bool = False) -> Path:
    """Run ``policy`` in ``env`` for ``steps`` steps and write every ``env.render()`` frame.

    Args:
        env: a gymnasium env made with ``render_mode="rgb_array"``.
        policy: ``policy(obs, info) -> action``; may have ``reset(env)``.
        steps: number of env steps (frames = steps + 1: the reset frame is included).
        path: output file, ``.mp4`` or ``.gif``.
        fps: frames per second; defaults to ``env.metadata["render_fps"]``.
        seed: passed to the first ``env.reset``; episodes that end are reset and continue.
        progress: show a tqdm bar on stderr.
    Returns the path written.
    """
    if getattr(env, "render_mode", None) != "rgb_array":
        raise ValueError("record() needs an env made with render_mode='rgb_array', "
                         f"got render_mode={getattr(env, 'render_mode', None)!r}")
    if not isinstance(steps, (int, np.integer)) or steps < 1:
        raise ValueError(f"steps must be a positive integer, got {steps!r}")
    fps = float(fps if fps is not None else env.metadata.get("render_fps", 10))
    if not fps > 0:
        raise ValueError(f"fps must be > 0, got {fps}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)

    options = getattr(policy, "reset_options", None)

    def restart(s):
        obs, info = env.reset(seed=s, options=options)
        if hasattr(policy, "reset"):
            policy.reset(env)
        return obs, info

    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=steps, desc=f"recording {path.name}", unit="step")
    writer = _open_writer(path, fps)
    try:
        obs, info = restart(seed)
        writer.append_data(even_frame(env.render()))
        for _ in range(steps):
            obs, _, terminated, truncated, info = env.step(policy(obs, info))
            writer.append_data(even_frame(env.render()))
            if terminated or truncated:
                obs, info = restart(None)
            if bar is not None:
                bar.update(1)
    finally:
        writer.close()
        if bar is not None:
            bar.close()
    return path
