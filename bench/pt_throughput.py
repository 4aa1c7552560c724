"""Path-tracing throughput against Mitsuba 3 `scalar_rgb` (both on all cores) on the same XML
scenes, at equal spp in one run: samples/s of each and the ratio; then the RMSE of each against a
long reference at equal time.

    python bench/pt_throughput.py [--spp 64] [--size 256] [--time 10] [--ref-spp 4096]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from common import REPO, print_table

from causticl.rendering.engine import render
from causticl.rendering.film import rmse
from causticl.scene import load_scene

sys.path.insert(0, str(REPO / "tests" / "support"))
from mitsuba_oracle import mitsuba_xml_text  # noqa: E402

SCENES = ["box", "gold-ring", "glass-sphere", "rough-plane"]


def mitsuba_scene(path: Path, spp: int, w: int, h: int):
    import mitsuba as mi

    mi.set_variant("scalar_rgb")
    params = {"spp": str(spp)}
    params.update({"res": str(w)} if path.stem == "box" else {"width": str(w), "height": str(h)})
    return mi.load_string(mitsuba_xml_text(path), **params)


def mitsuba_render(scene, spp: int, seed: int = 0):
    import mitsuba as mi

    t = time.perf_counter()
    img = np.array(mi.render(scene, seed=seed, spp=spp), dtype=np.float32)
    return img, time.perf_counter() - t


def mitsuba_equal_time(scene, seconds: float) -> tuple[np.ndarray, int]:
    """Mitsuba renders independent 16-spp passes until the time is spent; their mean."""
    acc, n, t0, k = None, 0, time.perf_counter(), 0
    while time.perf_counter() - t0 < seconds:
        img, _ = mitsuba_render(scene, 16, seed=1000 + k)
        acc = img.astype(np.float64) if acc is None else acc + img
        n += 16
        k += 1
    return (acc / k).astype(np.float32), n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("--size", type=int, default=256, help="image width (height follows the scene's aspect)")
    ap.add_argument("--time", type=float, default=10.0, help="equal-time budget per renderer")
    ap.add_argument("--ref-spp", type=int, default=4096)
    ap.add_argument("--scenes", default=",".join(SCENES))
    args = ap.parse_args()
    rows = []
    for name in args.scenes.split(","):
        path = REPO / "scenes" / f"{name}.xml"
        w = args.size
        h = w if name == "box" else w * 3 // 4
        sc = load_scene(path, width=w, height=h)
        render(sc, method="pt", spp=1, progress=False)  # build and first launch outside the timing
        ours = render(sc, method="pt", spp=args.spp, progress=False)
        ms = mitsuba_scene(path, args.spp, w, h)
        mitsuba_render(ms, 1)
        _, mt = mitsuba_render(ms, args.spp)
        n = w * h * args.spp
        ref = render(sc, method="pt", spp=args.ref_spp, seed=99, progress=False).image
        eq_ours = render(sc, method="pt", time=args.time, seed=7, progress=False)
        eq_mi, mi_spp = mitsuba_equal_time(ms, args.time)
        rows.append(
            {
                "scene": name,
                "causticl Ms/s": n / ours.stats["time_s"] / 1e6,
                "mitsuba Ms/s": n / mt / 1e6,
                "ratio": (n / ours.stats["time_s"]) / (n / mt),
                f"causticl spp@{args.time:g}s": eq_ours.stats["spp"],
                f"mitsuba spp@{args.time:g}s": mi_spp,
                "causticl rmse": rmse(eq_ours.image, ref),
                "mitsuba rmse": rmse(eq_mi, ref),
            }
        )
    print(f"PT at {args.spp} spp ({args.size} wide), equal time {args.time:g} s; reference: causticl PT {args.ref_spp} spp (agreement with Mitsuba is tested in tests/integrators/test_pt_mitsuba.py)")
    print_table(rows, list(rows[0]))


if __name__ == "__main__":
    main()
