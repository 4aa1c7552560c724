"""What the portability tests share: which OpenCL platforms are present, and tiny renders.

A platform the `portability` extra installs (Intel's CPU runtime, Oclgrind) that is absent makes
its tests skip with the install command; PoCL is a dependency and always present. A GPU present
(bench/gpu_check.sh) joins the platforms as `gpu`.
"""

from __future__ import annotations

import numpy as np
import pytest

import causticl
from causticl.opencl.device import PORTABILITY_EXTRA, list_devices, select_devices

# Spec words of the real platforms the tests render on, in the order they are compared.
RENDER_PLATFORMS = ("pocl", "intel", "gpu")
METHODS = ("pt", "sms", "sms-unbiased", "mnee", "reuse")


def _present(word: str) -> bool:
    try:
        devs = list_devices()
    except causticl.DeviceError:
        return False
    if word == "gpu":
        return any(d.is_gpu and not d.is_simulator for d in devs)
    try:
        select_devices(word)
    except causticl.InputError:
        return False
    return True


def skip_unless_present(word: str):
    """Skips the calling test where platform `word` is absent, saying how to install it."""
    if not _present(word):
        how = "no GPU on this machine" if word == "gpu" else f"no {word} OpenCL platform ({PORTABILITY_EXTRA})"
        pytest.skip(how)


def render_tiny(platform: str, method: str, *, width: int, height: int, spp: int, seed: int, scene: str = "ring"):
    """Image (float64) and stats of a built-in scene's render (`ring` unless named) on the platform's device."""
    scene = causticl.load_scene(scene, width=width, height=height)
    r = causticl.render(scene, method=method, spp=spp, seed=seed, device=platform, progress=False)
    return np.asarray(r.image, np.float64), r.stats
