"""The film: per-pixel sums of pass outputs, accumulated on the host in float64.

Kernels write one pass's per-pixel sums (each pixel has one writer); the host adds them here in
double precision, so long reference renders do not lose precision and the image is valid after
every pass.
"""

from __future__ import annotations

import numpy as np

from causticl.rendering import outliers


class Film:
    """clamped_layer: keep what the geometry clamp removed (the EXR layer `clamped`); cascades:
    render.outliers=reweight's cascade count, with its thresholds (outlier_min, outlier_base):
    the SMS contributions arrive in the cascades, and the images add them re-weighted."""

    def __init__(self, width: int, height: int, caustics_layer: bool = False, clamped_layer: bool = False, cascades: int = 0, outlier_min=0.25, outlier_base=8.0):
        self.width, self.height = width, height
        n = width * height
        self.rgb = np.zeros((n, 3), np.float64)
        self.count = np.zeros(n, np.float64)
        self.caustic = np.zeros((n, 3), np.float64) if caustics_layer else None
        self.clamped = np.zeros((n, 3), np.float64) if clamped_layer else None
        self.cascades = np.zeros((n, cascades, 3), np.float64) if cascades else None
        self.outlier_params = (float(outlier_min), float(outlier_base))
        self.nonfinite = 0
        self.spp = 0  # samples per pixel completed (every pixel gets the same number)

    def _region(self, a: np.ndarray, tile) -> np.ndarray:
        return a.reshape(self.height, self.width, *a.shape[1:])[tile.y : tile.y + tile.h, tile.x : tile.x + tile.w]

    def add_pass(self, tile, rgb_count: np.ndarray, nonfinite: np.ndarray, caustic: np.ndarray | None = None, clamped=None, cascades=None) -> None:
        """Adds one launch's per-pixel sums over `tile` (row-major within the tile)."""
        shape = (tile.h, tile.w)
        self._region(self.rgb, tile)[...] += rgb_count[:, :3].reshape(*shape, 3)
        self._region(self.count, tile)[...] += rgb_count[:, 3].reshape(shape)
        self.nonfinite += int(nonfinite.sum())
        if self.caustic is not None and caustic is not None:
            self._region(self.caustic, tile)[...] += caustic[:, :3].reshape(*shape, 3)
        if self.clamped is not None and clamped is not None:
            self._region(self.clamped, tile)[...] += clamped[:, :3].reshape(*shape, 3)
        if self.cascades is not None and cascades is not None:
            self._region(self.cascades, tile)[...] += cascades[:, :, :3].reshape(*shape, *self.cascades.shape[1:])

    def _normalise(self, a: np.ndarray) -> np.ndarray:
        w = np.maximum(self.count, 1.0)[:, None]
        return (a / w).reshape(self.height, self.width, 3).astype(np.float32)

    def _sms_sum(self) -> np.ndarray | float:
        """The re-weighted SMS contributions (render.outliers=reweight), else 0."""
        if self.cascades is None:
            return 0.0
        return outliers.reweight(self.cascades, self.width, self.height, *self.outlier_params)

    def image(self) -> np.ndarray:
        return self._normalise(self.rgb + self._sms_sum())

    def caustic_image(self) -> np.ndarray | None:
        return None if self.caustic is None else self._normalise(self.caustic + self._sms_sum())

    def clamped_image(self) -> np.ndarray | None:
        """What the geometry clamp removed, per pixel (None without the layer)."""
        return None if self.clamped is None else self._normalise(self.clamped)

    def state(self) -> dict:
        """Everything needed to continue this film later (checkpoints)."""
        s = {"rgb": self.rgb, "count": self.count, "nonfinite": self.nonfinite, "spp": self.spp}
        for name in ("caustic", "clamped", "cascades"):
            if getattr(self, name) is not None:
                s[name] = getattr(self, name)
        return s

    def load_state(self, s: dict) -> None:
        self.rgb[:] = s["rgb"]
        self.count[:] = s["count"]
        self.nonfinite = int(s["nonfinite"])
        self.spp = int(s["spp"])
        for name in ("caustic", "clamped", "cascades"):
            if getattr(self, name) is not None and name in s:
                getattr(self, name)[:] = s[name]


def rmse(image: np.ndarray, reference: np.ndarray) -> float:
    return float(np.sqrt(np.mean((image.astype(np.float64) - reference.astype(np.float64)) ** 2)))


def relmse(image: np.ndarray, reference: np.ndarray) -> float:
    """Relative MSE, mean((x - ref)^2 / (ref^2 + 1e-2)): the offset keeps dark pixels from dominating."""
    ref = reference.astype(np.float64)
    return float(np.mean((image.astype(np.float64) - ref) ** 2 / (ref**2 + 1e-2)))
