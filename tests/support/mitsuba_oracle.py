"""Mitsuba 3 (scalar_rgb) as an independent oracle, for the tests: renders of the same XML files
and the statistic comparing two sets of independent renders within their own variance. The
implementations are causticl.commands.report's (the references' validation ladder uses them too)."""

from __future__ import annotations

import numpy as np

from causticl.commands.report import agreement, block_means  # noqa: F401  (re-exported for the tests)
from causticl.commands.report import mitsuba_scene_text as mitsuba_xml_text  # noqa: F401
from causticl.commands.report import render_mitsuba as _render_mitsuba


def render_mitsuba(path, spp: int, seed: int, **params):
    """Mitsuba render at the size given as the scene's own parameters (width/height or res)."""
    if "res" in params:
        w = h = int(params["res"])
    else:
        w, h = int(params["width"]), int(params["height"])
    return _render_mitsuba(path, spp, seed, w, h)


def scene_header(width: int, height: int, fov: float, lookat: str, up: str = "0, 1, 0", max_depth: int = 6, integrator: str = "path") -> str:
    """The opening of a small test scene for both renderers: an integrator (Mitsuba's path tracer,
    depth 6, unless told), a perspective camera looking as `lookat` and `up` say, a box-filtered
    film; spp is the `$spp` default."""
    return f"""<scene version="3.0.0">
    <default name="width" value="{width}"/>
    <default name="height" value="{height}"/>
    <default name="spp" value="16"/>
    <integrator type="{integrator}"><integer name="max_depth" value="{max_depth}"/></integrator>
    <sensor type="perspective">
        <float name="fov" value="{fov}"/>
        <transform name="to_world"><lookat {lookat} up="{up}"/></transform>
        <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm">
            <integer name="width" value="$width"/><integer name="height" value="$height"/>
            <rfilter type="box"/>
        </film>
    </sensor>
"""


def write(folder, name: str, text: str):
    """Writes a test scene file and returns its path."""
    p = folder / name
    p.write_text(text)
    return p


def region_means(ours: list, theirs: list, mask) -> tuple[float, float, float]:
    """The mean over the pixels of `mask` (all channels) of two sets of independent renders: both
    means and the standard error of their difference, from the spread of the runs."""
    a = np.array([o.mean(axis=-1)[mask].mean() for o in ours])
    b = np.array([t.mean(axis=-1)[mask].mean() for t in theirs])
    se = np.hypot(a.std(ddof=1) / np.sqrt(len(a)), b.std(ddof=1) / np.sqrt(len(b)))
    return a.mean(), b.mean(), se


def pt_agreement(path, label: str, device, spp: int = 64, runs: int = 8, seed: int = 500, block: int = 8):
    """Independent path-traced renders of a scene file by causticl (seeds seed, seed + 1, ...)
    and by Mitsuba 3, at the file's own size; prints and returns their agreement() and the runs."""
    import time

    from causticl.rendering.engine import render
    from causticl.scene import load_scene

    scene = load_scene(path)
    t0 = time.perf_counter()
    results = [render(scene, method="pt", spp=spp, seed=seed + k, device=device, progress=False) for k in range(runs)]
    t1 = time.perf_counter()
    ours = [r.image.astype(np.float64) for r in results]
    h, w = ours[0].shape[:2]
    theirs = [render_mitsuba(path, spp, seed=k, width=str(w), height=str(h)) for k in range(runs)]
    t2 = time.perf_counter()
    a = agreement(ours, theirs, block=block)
    a["nonfinite"] = sum(r.stats["nonfinite_samples"] for r in results)
    print(f"{label}: causticl {a['mean_a']:.5f} ({t1 - t0:.1f} s), Mitsuba {a['mean_b']:.5f} ({t2 - t1:.1f} s), "
          f"ratio {a['mean_a'] / a['mean_b']:.4f} (se of the difference {a['mean_se'] / a['mean_b']:.4f}), "
          f"max |z| {a['max_abs_z']:.2f} < {a['threshold']:.2f}")
    return a, ours, theirs


def assert_agrees(a: dict, max_ratio_error: float) -> None:
    """Every block within the Bonferroni threshold, the means within four standard errors and
    their ratio within max_ratio_error of 1."""
    assert a["max_abs_z"] < a["threshold"], a
    assert abs(a["mean_a"] - a["mean_b"]) < 4.0 * a["mean_se"] + 1e-4, a
    assert abs(a["mean_a"] / a["mean_b"] - 1.0) < max_ratio_error, a


def sms_coating_agreement(folder, scene_text: str, label: str, device, spp: int, mitsuba_spp: int, runs: int = 6, seed: int = 10):
    """Biased SMS with the caustics layer against Mitsuba 3's path tracer on a mirror-over-floor
    scene whose text has a `{floor}` diffuse reflectance: prints the image's agreement (4-pixel
    blocks) and that of two regions, where SMS put its caustic (its layer above a quarter of its
    peak) and where the floor's coating alone shows the light (Mitsuba's render with a black
    base, above a tenth of its peak). Returns (agreement, [(region, mean_a, mean_b, se)])."""
    import time

    from causticl.rendering.engine import render
    from causticl.scene import load_scene

    path = write(folder, "mirror.xml", scene_text.format(floor="0.6, 0.5, 0.4"))
    scene = load_scene(path)
    t0 = time.perf_counter()
    results = [render(scene, method="sms", spp=spp, seed=seed + k, device=device, progress=False, caustics_layer=True) for k in range(runs)]
    t1 = time.perf_counter()
    ours = [r.image.astype(np.float64) for r in results]
    h, w = ours[0].shape[:2]
    theirs = [render_mitsuba(path, mitsuba_spp, seed=k, width=str(w), height=str(h)) for k in range(runs)]
    t2 = time.perf_counter()
    assert all(r.stats["nonfinite_samples"] == 0 for r in results)
    assert sum(r.stats["manifold"]["solutions"] for r in results) > 5000  # SMS did solve the caustic
    caustic = np.mean([r.caustic for r in results], axis=0).mean(axis=-1)
    coat = render_mitsuba(write(folder, "coat.xml", scene_text.format(floor="0")), 256, seed=99, width=str(w), height=str(h)).mean(axis=-1)
    masks = {"caustic": caustic > 0.25 * caustic.max(), "coating's reflection": coat > 0.1 * coat.max()}
    assert all(m.sum() >= 10 for m in masks.values())
    a = agreement(ours, theirs, block=4)
    print(f"{label}: causticl {a['mean_a']:.5f} ({t1 - t0:.1f} s), Mitsuba {a['mean_b']:.5f} ({t2 - t1:.1f} s), "
          f"ratio {a['mean_a'] / a['mean_b']:.4f} (se {a['mean_se'] / a['mean_b']:.4f}), max |z| {a['max_abs_z']:.2f} < {a['threshold']:.2f}")
    regions = []
    for name, mask in masks.items():
        mean_a, mean_b, se = region_means(ours, theirs, mask)
        print(f"  {name} ({mask.sum()} pixels): causticl {mean_a:.4f}, Mitsuba {mean_b:.4f}, ratio {mean_a / mean_b:.4f} (se {se / mean_b:.4f})")
        regions.append((name, mean_a, mean_b, se))
    return a, regions
