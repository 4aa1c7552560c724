"""The bias of the biased SMS estimators: for `sms` and `reuse` at increasing spp on the paper's
four scenes, the caustic energy (the caustics layer's mean luminance) as a share of the unbiased
reference's, an `sms-unbiased` render made here (or read from bench/results/, which git
ignores), over the whole image and without the brightest 0.1 % of pixels (at least one): in
"share trimmed" the reference's brightest (the folds and foci, where the geometry term is
unbounded), the same pixels in both; in "share w/o own top" each image's own brightest (what a
single fold firefly of the method, which lands anywhere, weighs); with the geometry clamp on
(the methods' default) and off. The clamp's share of the deficit is given apart.

One render per method and spp gives both: it renders with the clamp on and the `clamped` layer
(what the clamp removed, per pixel); the same random streams without the clamp find the same
solutions, so the unclamped caustics are the clamped ones plus that layer (tests/integrators/
test_clamp.py checks the identity).

    python bench/bias.py [--scenes plane,sphere,slab,ring-normalmapped] [--spp 16,64,256,1024]
                         [--size 128x72] [--ref-spp 4096] [--methods sms,reuse]

--size applies to every scene but the ring, which keeps its 4:3 (--size WxH gives it W*15/16 x
H*5/4, so 128x72 gives the ring 120x90).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from common import RESULTS, print_table, write_json

from causticl.rendering.engine import render
from causticl.scene import load_scene

LUMA = np.array([0.2126, 0.7152, 0.0722])
TRIM = 0.001  # the brightest share of pixels left out


def scene_size(name: str, size: tuple[int, int]) -> tuple[int, int]:
    w, h = size
    return (w * 15 // 16, h * 5 // 4) if name.startswith("ring") else (w, h)


def luminance(img: np.ndarray) -> np.ndarray:
    return img.astype(np.float64)[..., :3] @ LUMA


def unbiased_reference(name: str, size: tuple[int, int], spp: int, seed: int = 1000) -> np.ndarray:
    """The caustics layer's luminance of an sms-unbiased render, cached under bench/results/."""
    path = RESULTS / f"bias_ref_{name}_{size[0]}x{size[1]}_{spp}spp.npy"
    if path.exists():
        return np.load(path)
    scene = load_scene(name, width=size[0], height=size[1])
    r = render(scene, method="sms-unbiased", spp=spp, seed=seed, progress=False, caustics_layer=True)
    lum = luminance(r.caustic)
    RESULTS.mkdir(parents=True, exist_ok=True)
    np.save(path, lum)
    return lum


def without_own_top(lum: np.ndarray) -> float:
    """Mean over the pixels left after the image's own brightest TRIM share (at least one)."""
    v = np.sort(lum.ravel())
    return float(v[: len(v) - max(1, int(TRIM * len(v)))].mean())


def shares(lum: np.ndarray, ref: np.ndarray, keep: np.ndarray) -> tuple[float, float]:
    """(whole image, without the trimmed pixels) energy as a share of the reference's."""
    return float(lum.mean() / ref.mean()), float(lum[keep].mean() / ref[keep].mean())


def measure(name: str, method: str, size, spp: int, ref: np.ndarray, keep: np.ndarray, seed: int) -> dict:
    scene = load_scene(name, width=size[0], height=size[1])
    r = render(scene, method=method, spp=spp, seed=seed, progress=False, caustics_layer=True)
    on = luminance(r.caustic)
    off = on + luminance(r.clamped)
    s_on, t_on = shares(on, ref, keep)
    s_off, t_off = shares(off, ref, keep)
    deficit = 1.0 - s_on
    return {
        "scene": name,
        "method": method,
        "spp": spp,
        "share": s_on,
        "share trimmed": t_on,
        "share w/o own top": without_own_top(on) / without_own_top(ref),
        "share no clamp": s_off,
        "trimmed no clamp": t_off,
        "clamp's part of deficit": (s_off - s_on) / deficit if abs(deficit) > 1e-12 else 0.0,
        "clamped weight": r.stats["manifold"]["clamped_weight_fraction"],
        "clamped": r.stats["manifold"]["clamped"],
    }


def parse_size(text: str) -> tuple[int, int]:
    w, h = text.lower().split("x")
    return int(w), int(h)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", default="plane,sphere,slab,ring-normalmapped")
    ap.add_argument("--methods", default="sms,reuse")
    ap.add_argument("--spp", default="16,64,256,1024")
    ap.add_argument("--size", default="128x72", help="WxH (the ring: see above)")
    ap.add_argument("--ref-spp", type=int, default=4096, help="samples of the sms-unbiased reference")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", help="write the rows here")
    args = ap.parse_args()
    rows = []
    for name in [s for s in args.scenes.split(",") if s]:
        size = scene_size(name, parse_size(args.size))
        ref = unbiased_reference(name, size, args.ref_spp)
        keep = ref < np.quantile(ref, 1.0 - TRIM)
        if keep.all():  # fewer than 1000 pixels: leave out the brightest one
            keep = ref < ref.max()
        for method in [m for m in args.methods.split(",") if m]:
            for spp in [int(s) for s in args.spp.split(",") if s]:
                rows.append(measure(name, method, size, spp, ref, keep, args.seed))
                print("  ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in rows[-1].items()), flush=True)
    print(f"\ncaustic energy as a share of sms-unbiased's ({args.ref_spp} spp), clamp on (default) and off; "
          f"trimmed: without the reference's brightest {TRIM:.1%} of pixels; size {args.size}")
    print_table(rows, ["scene", "method", "spp", "share", "share trimmed", "share w/o own top", "share no clamp", "trimmed no clamp", "clamp's part of deficit", "clamped weight", "clamped"])
    if args.json:
        write_json(Path(args.json), rows)


if __name__ == "__main__":
    main()
