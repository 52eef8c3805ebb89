"""Pictures of a closed-loop run: annotated frames, an animated GIF, a PNG strip.

Frames come from pybullet's TinyRenderer (CPU); the person's hand trail and the predicted
end-effector path are projected with the same camera and drawn with Pillow.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from phasefilter.sim.arm import ArmSimulator
from phasefilter.sim.scenario import LoopResult


def annotate(
    sim: ArmSimulator,
    image: NDArray[np.uint8],
    trail: NDArray[np.float64],
    path: NDArray[np.float64],
    caption: str = "",
):
    """Draw the hand trail (red) and predicted end-effector path (blue) on a frame.

    Parameters
    ----------
    sim : ArmSimulator
        For its camera.
    image : array of uint8, shape (h, w, 3)
    trail : array, shape (n, 3)
        Observed hand positions so far (NaN rows skipped), metres.
    path : array, shape (k, 3)
        Predicted end-effector positions from now on, metres.
    caption : str

    Returns
    -------
    PIL.Image.Image
    """
    from PIL import Image, ImageDraw

    h, w = image.shape[:2]
    frame = Image.fromarray(image)
    draw = ImageDraw.Draw(frame)
    trail = trail[np.isfinite(trail).all(axis=1)]
    if trail.shape[0] > 1:
        draw.line([tuple(p) for p in sim.project(trail, w, h)], fill=(220, 40, 30), width=2)
    if path.shape[0] > 1:
        pts = [tuple(p) for p in sim.project(path, w, h)]
        draw.line(pts, fill=(30, 90, 230), width=2)
        x, y = pts[-1]
        draw.ellipse([x - 4, y - 4, x + 4, y + 4], outline=(30, 90, 230), width=2)
    if caption:
        draw.rectangle([0, h - 16, w, h], fill=(255, 255, 255))
        draw.text((4, h - 14), caption, fill=(0, 0, 0))
    return frame


def frames_of(sim: ArmSimulator, result: LoopResult, every: int) -> list:
    """Annotated PIL frames of a run recorded with ``LoopConfig(record_frames=every)``."""
    images = []
    for n, (image, path) in enumerate(result.frames):
        i = min(n * every, result.t.size - 1)
        best = int(np.argmax(result.probabilities[i]))
        state = "moving" if result.t[i] >= result.reaction_time else "waiting"
        caption = (
            f"{result.policy} t={result.t[i]:4.2f}s {result.names[best]} "
            f"p={result.probabilities[i, best]:.2f} arm {state}"
        )
        images.append(annotate(sim, image, result.y[: i + 1], path, caption))
    return images


def save_gif(images: Sequence, path: str | Path, fps: float = 12.5) -> Path:
    """Write PIL images as a looping animated GIF."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    images[0].save(
        path, save_all=True, append_images=list(images[1:]), duration=int(1000 / fps), loop=0
    )
    return path


def save_strip(images: Sequence, path: str | Path, n_panels: int = 6) -> Path:
    """Write ``n_panels`` evenly spaced frames side by side as one PNG."""
    from PIL import Image

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    picks = [images[int(i)] for i in np.linspace(0, len(images) - 1, min(n_panels, len(images)))]
    w, h = picks[0].size
    strip = Image.new("RGB", (w * len(picks), h), (255, 255, 255))
    for k, image in enumerate(picks):
        strip.paste(image, (k * w, 0))
    strip.save(path)
    return path
