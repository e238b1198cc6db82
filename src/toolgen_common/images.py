"""Writing pictures: a matplotlib figure as an RGB image and a list of them as an animated GIF (Pillow), the
one writer every role uses. Imports matplotlib and Pillow only when called."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def figure_image(figure) -> np.ndarray:
    """(H, W, 3) uint8 RGB of a matplotlib figure drawn with an Agg canvas."""
    figure.canvas.draw()
    return np.asarray(figure.canvas.buffer_rgba())[..., :3].copy()


def write_gif(path: str | Path, images: list[np.ndarray], fps: float = 8.0) -> Path:
    """Frames (each (H, W, 3) uint8, same size) -> an animated GIF at `fps`, looping; creates the folder.
    Raises ValueError for no frames or frames of different sizes."""
    from PIL import Image

    if not images:
        raise ValueError("write_gif needs at least one frame")
    shapes = {np.shape(image) for image in images}
    if len(shapes) != 1:
        raise ValueError(f"write_gif: frames differ in size: {sorted(shapes)}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    frames = [Image.fromarray(np.asarray(image, dtype=np.uint8)) for image in images]
    frames[0].save(path, save_all=True, append_images=frames[1:], duration=int(1000 / fps), loop=0, optimize=True)
    return path
