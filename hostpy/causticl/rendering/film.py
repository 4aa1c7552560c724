"""The film: per-pixel sums of pass outputs, accumulated on the host in float64.

Kernels write one pass's per-pixel sums (each pixel has one writer); the host adds them here in
double precision, so long reference renders do not lose precision and the image is valid after
every pass.
"""

from __future__ import annotations

import numpy as np


class Film:
    def __init__(self, width: int, height: int, caustics_layer: bool = False):
        self.width, self.height = width, height
        n = width * height
        self.rgb = np.zeros((n, 3), np.float64)
        self.count = np.zeros(n, np.float64)
        self.caustic = np.zeros((n, 3), np.float64) if caustics_layer else None
        self.nonfinite = 0
        self.spp = 0  # samples per pixel completed (every pixel gets the same number)

    def _region(self, a: np.ndarray, tile) -> np.ndarray:
        return a.reshape(self.height, self.width, *a.shape[1:])[tile.y : tile.y + tile.h, tile.x : tile.x + tile.w]

    def add_pass(self, tile, rgb_count: np.ndarray, nonfinite: np.ndarray, caustic: np.ndarray | None = None) -> None:
        """Adds one launch's per-pixel sums over `tile` (row-major within the tile)."""
        shape = (tile.h, tile.w)
        self._region(self.rgb, tile)[...] += rgb_count[:, :3].reshape(*shape, 3)
        self._region(self.count, tile)[...] += rgb_count[:, 3].reshape(shape)
        self.nonfinite += int(nonfinite.sum())
        if self.caustic is not None and caustic is not None:
            self._region(self.caustic, tile)[...] += caustic[:, :3].reshape(*shape, 3)

    def _normalise(self, a: np.ndarray) -> np.ndarray:
        w = np.maximum(self.count, 1.0)[:, None]
        return (a / w).reshape(self.height, self.width, 3).astype(np.float32)

    def image(self) -> np.ndarray:
        return self._normalise(self.rgb)

    def caustic_image(self) -> np.ndarray | None:
        return None if self.caustic is None else self._normalise(self.caustic)

    def state(self) -> dict:
        """Everything needed to continue this film later (checkpoints)."""
        s = {"rgb": self.rgb, "count": self.count, "nonfinite": self.nonfinite, "spp": self.spp}
        if self.caustic is not None:
            s["caustic"] = self.caustic
        return s

    def load_state(self, s: dict) -> None:
        self.rgb[:] = s["rgb"]
        self.count[:] = s["count"]
        self.nonfinite = int(s["nonfinite"])
        self.spp = int(s["spp"])
        if self.caustic is not None and "caustic" in s:
            self.caustic[:] = s["caustic"]


def rmse(image: np.ndarray, reference: np.ndarray) -> float:
    return float(np.sqrt(np.mean((image.astype(np.float64) - reference.astype(np.float64)) ** 2)))


def relmse(image: np.ndarray, reference: np.ndarray) -> float:
    """Relative MSE, mean((x - ref)^2 / (ref^2 + 1e-2)): the offset keeps dark pixels from dominating."""
    ref = reference.astype(np.float64)
    return float(np.mean((image.astype(np.float64) - ref) ** 2 / (ref**2 + 1e-2)))
