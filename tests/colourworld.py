"""A terrain whose safe and unsafe ground differ only in hue: for the colour tests (issue 29)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from touchdownd.terrain.model import TerrainModel

# the same luma (0.299 R + 0.587 G + 0.114 B): unsafe red, safe green (BGR)
RED = (60, 60, 200)
GREEN = (60, 131, 60)


def red_green(n: int, square: int = 40) -> tuple[np.ndarray, np.ndarray]:
    """(BGR image n x n, unsafe mask): a checkerboard of ``square``-cell red (unsafe) and green squares."""
    r, c = np.indices((n, n))
    unsafe = ((r // square) + (c // square)) % 2 == 0
    bgr = np.zeros((n, n, 3), np.uint8)
    bgr[unsafe], bgr[~unsafe] = RED, GREEN
    return bgr, unsafe


def save_red_green_terrain(path: Path, n: int, square: int = 40, res: float = 0.25) -> None:
    """A flat terrain model (100 m up, grey all one value) of ``red_green`` saved at ``path``."""
    bgr, unsafe = red_green(n, square)
    TerrainModel(
        height_m=np.full((n, n), 100.0, np.float32),
        grey=np.full((n, n), 100.0 / 255.0, np.float32),
        valid=np.ones((n, n), bool),
        water=np.zeros((n, n), bool),
        safety=np.where(unsafe, 0.0, 1.0).astype(np.float32),
        resolution_m=res,
        origin=(0.0, 0.0),
        unit_m=1.0,
        colour=bgr,
    ).save(path)
