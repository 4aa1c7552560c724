"""What error measurements share: how a reference is made and described, the statistic that says two renderers agree within their own noise, and reading error-vs-time curves.

Used by `causticl compare`, `causticl bench devices` and bench/make_references.py.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np

from causticl.commands.common import write_json  # noqa: F401  (bench/make_references.py writes with it)
from causticl.errors import InputError
from causticl.imageio import read_metadata
from causticl.scene import load_scene
from causticl.upload.features import derive_features

# References are rendered from their own random streams: a method rendered with the default seed
# 0 against a reference of seed 0 would share its first samples with it and look too good.
REFERENCE_SEED = 0x5EED

# Bench resolutions on a 2-core machine (the paper's aspect ratios at a quarter of its
# size). The small test scenes keep the size their files give.
BENCH_RESOLUTION = {
    "plane": (480, 270),
    "sphere": (480, 270),
    "slab": (480, 270),
    "plane-rough": (480, 270),
    "ring": (360, 270),
    "ring-normalmapped": (360, 270),
}

# The reference method per built-in scene, and why. PT is the reference only where it converges:
# no specular caster at all, or a caster lit by a light large enough that a diffuse bounce finds
# it often (the test scenes' lights are 1.2 to 5 units wide, a few units from the caster). The
# paper's scenes light their casters with lights 0.04 to 0.4 units wide, 17 to 50 units away: PT
# almost never finds their caustics, so their reference is unbiased SMS, validated against PT
# where both converge (ladder step 2). Widths are those of the scene files' emitter rectangles.
REFERENCE_METHODS = {
    "box": ("pt", "no specular caster: path tracing is the exact method"),
    "gold-ring": ("pt", "a 5-unit light 20 units away: PT converges on the ring's caustic in seconds"),
    "rough-plane": ("pt", "a 3-unit light 10 units away and a rough caster: PT converges"),
    "glass-sphere": ("pt", "a 1.2-unit light 5 units away: PT converges on the refraction caustic"),
    "plane": ("sms-unbiased", "a 0.2-unit light 50 units away: PT cannot find the mirror's caustic"),
    "plane-rough": ("sms-unbiased", "a 0.2-unit light 50 units away: PT cannot find the glossy caustic"),
    "sphere": ("sms-unbiased", "a 0.4-unit light 50 units away: PT cannot find the refraction caustic"),
    "slab": ("sms-unbiased", "a 0.04-unit light: PT cannot find the caustic through the double slab"),
    "ring": ("sms-unbiased", "a 0.2-unit light 17 units away: PT cannot converge on the cardioid"),
    "ring-normalmapped": ("sms-unbiased", "a 0.2-unit light 17 units away: PT cannot converge on the caustic"),
}

# Image means must agree within this many standard errors (a 1-in-15,000 false alarm).
MEAN_AGREE_SE = 4.0

# Floor for the logarithms of times and errors (an exact image has RMSE 0).
_LOG_TINY = 1e-30


def reference_method(scene) -> tuple[str, str]:
    """(method, reason) for a reference of `scene` (a Scene or a built-in name). A scene not in
    the table gets unbiased SMS when it has specular casters (it converges wherever PT does, and
    also where the light is small), else PT."""
    name = scene if isinstance(scene, str) else scene.name
    if name in REFERENCE_METHODS:
        return REFERENCE_METHODS[name]
    if isinstance(scene, str):
        scene = load_scene(scene)
    if derive_features(scene, "sms-unbiased").has("SMS"):
        return "sms-unbiased", "specular casters: unbiased SMS (converges where PT does, and with small lights)"
    return "pt", "no specular caster: path tracing is the exact method"


# ---------------------------------------------------------------------------------------------
# reference metadata: references/<scene>.json beside references/<scene>.exr


def reference_meta_path(exr_path) -> Path:
    return Path(exr_path).with_suffix(".json")


def write_reference_meta(exr_path, meta: dict) -> Path:
    """Writes the description of how a reference was made beside it."""
    return write_json(reference_meta_path(exr_path), meta)


def read_reference_meta(exr_path) -> dict | None:
    """The reference's JSON description, else what `causticl render` stored in the EXR's
    header (method, spp, seed, ...), else None."""
    path = reference_meta_path(exr_path)
    if path.is_file():
        return json.loads(path.read_text())
    if not Path(exr_path).is_file():
        return None
    try:
        meta = read_metadata(exr_path)
    except InputError:  # not an image OpenImageIO reads: no description
        return None
    return meta or None


def combine_runs(images: list[np.ndarray], spps: list[int]) -> tuple[np.ndarray, float]:
    """Independent renders of one scene merged by their sample counts, and the RMSE of the
    merged image's own noise: the variance of each pixel's mean estimated from the spread of the
    runs (each run's mean has variance sigma^2 / n_k, so sum n_k (x_k - x)^2 / (K - 1)
    estimates sigma^2, and sigma^2 / sum n_k is the merged image's variance)."""
    x = np.stack([np.asarray(i, np.float64) for i in images])
    n = np.asarray(spps, np.float64).reshape(-1, *([1] * (x.ndim - 1)))
    total = float(n.sum())
    mean = (x * n).sum(axis=0) / total
    if len(images) < 2:
        return mean.astype(np.float32), float("nan")
    sigma2 = (n * (x - mean) ** 2).sum(axis=0) / (len(images) - 1)
    return mean.astype(np.float32), float(math.sqrt(np.mean(sigma2 / total)))


# ---------------------------------------------------------------------------------------------
# agreement of two renderers within their own noise (validation ladder, image tests)


def block_means(img: np.ndarray, block: int) -> np.ndarray:
    """Means over block x block pixel blocks (the image cropped to whole blocks), per channel."""
    img = np.asarray(img, np.float64)
    h, w = img.shape[0] // block * block, img.shape[1] // block * block
    a = img[:h, :w].reshape(h // block, block, w // block, block, -1)
    return a.mean(axis=(1, 3))


def agreement(a_runs: list[np.ndarray], b_runs: list[np.ndarray], block: int = 8, alpha: float = 1e-3) -> dict:
    """Do two renderers produce the same expected image? Independent runs of each; per block
    and channel a two-sample z statistic, the variances taken from the spread of the runs, so the
    tolerance is the renders' own noise. The threshold is a Student-t quantile (runs - 2 degrees
    of freedom) Bonferroni-corrected over all blocks: under agreement, max |z| exceeds it with
    probability at most alpha. Blocks constant in both (a black background) carry no evidence.
    Also compares the image means within four standard errors.

    Returns max_abs_z, threshold, mean_a, mean_b, mean_se, blocks, agree (bool)."""
    if len(a_runs) < 2 or len(b_runs) < 2:
        raise ValueError("agreement needs at least two independent runs of each renderer")
    from scipy import stats  # a test and bench dependency, not a runtime one

    A = np.stack([block_means(x, block) for x in a_runs])
    B = np.stack([block_means(x, block) for x in b_runs])
    va = A.var(axis=0, ddof=1) / len(a_runs)
    vb = B.var(axis=0, ddof=1) / len(b_runs)
    diff = A.mean(axis=0) - B.mean(axis=0)
    informative = (va + vb) > 0.0
    z = np.zeros_like(diff)
    z[informative] = diff[informative] / np.sqrt(va[informative] + vb[informative])
    z[~informative & (diff != 0.0)] = np.inf  # identical runs yet different means: a real difference
    blocks = int(z.size)
    dof = len(a_runs) + len(b_runs) - 2
    threshold = float(stats.t.ppf(1.0 - alpha / (2 * blocks), dof))
    ma = np.array([np.mean(x) for x in a_runs])
    mb = np.array([np.mean(x) for x in b_runs])
    mean_se = float(math.sqrt(ma.var(ddof=1) / len(ma) + mb.var(ddof=1) / len(mb)))
    max_z = float(np.abs(z).max())
    means_agree = abs(ma.mean() - mb.mean()) <= MEAN_AGREE_SE * mean_se
    return {
        "max_abs_z": max_z,
        "threshold": threshold,
        "mean_a": float(ma.mean()),
        "mean_b": float(mb.mean()),
        "mean_se": mean_se,
        "blocks": blocks,
        "agree": bool(max_z < threshold and means_agree),
    }



# ---------------------------------------------------------------------------------------------
# error-vs-time curves (stats['progress'])


def time_to_rmse(progress: list[dict], target: float) -> float | None:
    """Render time at which the error curve first reaches `target`, interpolated linearly in
    log time and log RMSE between the two samples that bracket it (RMSE falls as a power of
    the time); None if the curve never gets there."""
    prev = None
    for s in progress:
        t, e = float(s["time_s"]), float(s["rmse"])
        if e <= target:
            if prev is None or prev[1] <= e:
                return t
            t0, e0 = prev
            lt0, lt1 = math.log(max(t0, _LOG_TINY)), math.log(max(t, _LOG_TINY))
            le0, le1, lg = math.log(max(e0, _LOG_TINY)), math.log(max(e, _LOG_TINY)), math.log(max(target, _LOG_TINY))
            return float(math.exp(lt0 + (lt1 - lt0) * (le0 - lg) / (le0 - le1)))
        prev = (t, e)
    return None


def loglog_slope(progress: list[dict]) -> float | None:
    """Least-squares slope of log RMSE against log time (-0.5 for an unbiased method whose
    samples cost the same all along); None with fewer than two samples."""
    pts = [(float(s["time_s"]), float(s["rmse"])) for s in progress if s["time_s"] > 0 and s["rmse"] > 0]
    if len(pts) < 2:
        return None
    lt = np.log([p[0] for p in pts])
    le = np.log([p[1] for p in pts])
    if np.ptp(lt) == 0.0:
        return None
    return float(np.polyfit(lt, le, 1)[0])


# ---------------------------------------------------------------------------------------------
# Mitsuba 3 (ladder step 1): the same XML scenes, causticl's own flags removed

_CAUSTIC_FLAG = re.compile(r'<boolean\s+name="caustic_[a-z_]+"\s+value="[a-zA-Z]+"\s*/>')
_DEFAULT = re.compile(r'<default\s+name="([A-Za-z_][A-Za-z0-9_]*)"')


def mitsuba_scene_text(path) -> str:
    """The XML as Mitsuba 3 accepts it: causticl's caustic_* flags are not Mitsuba properties."""
    return _CAUSTIC_FLAG.sub("", Path(path).read_text())


def mitsuba_size_params(path, width: int, height: int) -> dict[str, str]:
    """The <default> parameters that set an XML scene's film size: width/height, or one `res`
    for a square film."""
    names = set(_DEFAULT.findall(Path(path).read_text()))
    if {"width", "height"} <= names:
        return {"width": str(width), "height": str(height)}
    if "res" in names:
        if width != height:
            raise ValueError(f"{path}: a square scene (parameter res), asked for {width}x{height}")
        return {"res": str(width)}
    raise ValueError(f"{path}: no width/height or res parameter to set the film size")


def render_mitsuba(path, spp: int, seed: int, width: int, height: int) -> np.ndarray:
    """Mitsuba 3 `scalar_rgb` render of an XML scene at width x height (float64, H x W x 3)."""
    import mitsuba as mi

    return np.array(mi.render(load_mitsuba(path, spp, width, height), seed=seed, spp=spp), dtype=np.float64)[..., :3]


def load_mitsuba(path, spp: int, width: int, height: int):
    """The Mitsuba 3 `scalar_rgb` scene of an XML file at width x height and spp."""
    import mitsuba as mi

    mi.set_variant("scalar_rgb")
    # The scene's own files (meshes, images) are named relative to its folder, which load_string
    # does not know: it is searched first while this scene loads.
    resolver = mi.file_resolver()
    saved = [resolver[i] for i in range(len(resolver))]
    resolver.prepend(str(Path(path).resolve().parent))
    try:
        return mi.load_string(mitsuba_scene_text(path), spp=str(spp), **mitsuba_size_params(path, width, height))
    finally:
        resolver.clear()
        for folder in saved:
            resolver.append(folder)
