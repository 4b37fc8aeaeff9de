"""Side-by-side episode videos: RGB | depth | semantic, as GIF or MP4 (imageio)."""

from __future__ import annotations

import imageio.v2 as imageio
import numpy as np

from ecl_jax.scenes.classes import color_table


def episode_frames(rgb: np.ndarray, depth: np.ndarray, semantic: np.ndarray, max_depth: float = 5.0,
                   scale: int = 2) -> np.ndarray:
    """(T, H, scale*3W... ) uint8 frames from (T, H, W, 3) rgb, (T, H, W, 1) depth, (T, H, W) semantic."""
    depth_img = (np.clip(depth[..., 0] / max_depth, 0, 1) * 255).astype(np.uint8)
    depth_rgb = np.repeat(depth_img[..., None], 3, axis=-1)
    sem_rgb = np.asarray(color_table(), np.uint8)[np.clip(semantic, 0, len(color_table()) - 1)]
    frames = np.concatenate([rgb.astype(np.uint8), depth_rgb, sem_rgb], axis=2)
    return frames.repeat(scale, axis=1).repeat(scale, axis=2)


def write_video(path: str, frames: np.ndarray, fps: int = 8) -> None:
    """Writes (T, H, W, 3) uint8 frames; ``.gif`` by imageio's pillow plugin, ``.mp4`` needs imageio-ffmpeg."""
    if path.endswith(".gif"):
        imageio.mimsave(path, list(frames), duration=1.0 / fps, loop=0)
    else:
        imageio.mimsave(path, list(frames), fps=fps)
