"""`causticl compare`: methods at equal render time against a reference.

    causticl compare SCENE --reference REF.exr --time SECONDS --methods pt,sms,reuse --out DIR

Each method renders for the same wall time on the same device, one after another in one run;
its build (and the driver's first-launch code generation, see `warm_up`) is kept out of that
time. DIR gets results.json, error_vs_time.png, grid.png and one EXR per method.

The grid's zoomed inset is a square window of INSET_FRACTION of the image's smaller side, placed
where the methods differ most from the reference within its caustics: the window with the
largest sum of the per-pixel relative squared error (the terms of relMSE, mean((x - ref)^2 /
(ref^2 + RELMSE_EPS)), averaged over the methods, each pixel clipped at the ERROR_CLIP_QUANTILE quantile so that a lone firefly cannot pick
the window) weighted by the fraction of the reference pixel's light that its caustics layer holds.
A reference without a caustics layer (bench/make_references.py writes one) weighs every pixel
alike; where the methods do not differ from it at all, the window is the caustics layer's
brightest.

results.json also gives each method's RMSE without its worst TRIM_FRACTION of pixels
(rmse_trimmed): one firefly can hold most of an image's squared error.
"""

from __future__ import annotations

import copy
import sys
import time as _time
from pathlib import Path

import numpy as np

from causticl.commands.common import EXIT_INTERRUPTED, EXIT_OK, load_scene_from_args, write_json
from causticl.commands.report import read_reference_meta
from causticl.errors import InputError
from causticl.imageio import read_image, tonemap, write_image
from causticl.opencl.device import select_devices
from causticl.rendering.engine import load_reference, open_session, run_passes
from causticl.scene.checks import METHODS
from causticl.version import __version__

DEFAULT_METHODS = "pt,sms,reuse"
INSET_FRACTION = 0.25
MIN_INSET = 8  # pixels: smaller insets show nothing
ERROR_CLIP_QUANTILE = 0.999
TRIM_FRACTION = 0.001  # the pixels rmse_trimmed leaves out (by squared error)
RELMSE_EPS = 1e-2  # relMSE's denominator offset (rendering.film.relmse): dark pixels do not dominate
LUMINANCE = np.array([0.2126, 0.7152, 0.0722])  # Rec. 709
# The warm-up render's film side: enough pixels for one work-group, few enough to cost nothing.
WARMUP_SIDE = 8
# Figure layout: inches per image column, dots per inch.
COLUMN_INCHES = 2.6
FIGURE_DPI = 150


def register(subparsers) -> None:
    p = subparsers.add_parser("compare", help="equal-time comparison of methods against a reference")
    p.add_argument("scene", help="built-in scene name or a .toml / Mitsuba .xml file")
    p.add_argument("--reference", required=True, help="reference EXR; the render takes its size unless --width/--height are given")
    p.add_argument("--time", type=float, required=True, help="render time per method, seconds (build excluded)")
    p.add_argument("--methods", default=DEFAULT_METHODS, help=f"comma-separated methods (default {DEFAULT_METHODS})")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--width", type=int)
    p.add_argument("--height", type=int)
    p.add_argument("--device", help="cpu, gpu, P:D or part of a platform or device name (one device)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scene or method parameter")
    p.add_argument("--exposure", type=float, default=0.0, help="exposure of the PNG grid, in stops")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_compare)


def parse_methods(text: str) -> list[str]:
    out: list[str] = []
    for m in (t.strip() for t in text.split(",")):
        if not m:
            continue
        if m not in METHODS:
            raise InputError(f"--methods: unknown method '{m}' (choose from {', '.join(METHODS)})")
        if m not in out:
            out.append(m)
    if not out:
        raise InputError("--methods: no method given")
    return out


def read_reference(path, width: int, height: int) -> tuple[np.ndarray, np.ndarray | None, dict | None]:
    """(image, caustics layer or None, description or None); exit 2 on a missing file or a
    size that is not the render's."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"--reference: {p}: no such file")
    ref = load_reference(p, width, height)
    try:
        caustic = read_image(p, layer="caustics")
    except InputError:
        caustic = None
    return ref, caustic, read_reference_meta(p)


def warm_up(scene, method: str, device) -> float:
    """Renders one sample of a WARMUP_SIDE-pixel square copy of the scene on `device`, and
    returns how long that took. Drivers generate a kernel's native code at its first launch
    (PoCL: about a second per kernel): that is build time, and without this it would land in the
    first timed pass of the method."""
    small = copy.deepcopy(scene)
    small.camera.width = small.camera.height = WARMUP_SIDE
    small.camera.crop_size = None
    t0 = _time.perf_counter()
    run_passes(open_session(small, method, device), spp=1, seed=0)
    return _time.perf_counter() - t0


def compare(scene, reference: np.ndarray, time_budget: float, methods: list[str], *, device=None, seed: int = 0, progress: bool = False, log=None) -> tuple[dict, dict]:
    """Renders each method for `time_budget` seconds on one device. Returns (per-method results
    as written to results.json, method -> image); stops early, with what was done, on Ctrl-C
    (results then carry interrupted=True)."""
    log = log or (lambda msg: None)
    dev = select_devices(device)[0] if not hasattr(device, "cl_device") else device
    results: dict[str, dict] = {}
    images: dict[str, np.ndarray] = {}
    for method in methods:
        log(f"{method}: building and warming up on {dev.name}")
        warm_s = warm_up(scene, method, dev)
        sess = open_session(scene, method, dev)
        log(f"{method}: rendering for {time_budget:g} s")
        r = run_passes(sess, time=time_budget, seed=seed, reference=reference, progress=progress)
        s = r.stats
        manifold = s.get("manifold")
        results[method] = {
            "spp": s["spp"],
            "time_s": s["time_s"],
            "rmse": s["error"]["rmse"],
            "relmse": s["error"]["relmse"],
            "rmse_trimmed": trimmed_rmse(r.image, reference),
            "newton_iterations_mean": manifold["newton_iterations_mean"] if manifold else None,
            "walks": manifold["walks"] if manifold else None,
            "build_s": s["build_s"],
            "cache_hit": s["cache_hit"],
            "warmup_s": warm_s,
            "samples_per_second": s["samples_per_second"],
            "nonfinite_samples": s["nonfinite_samples"],
            "features": s["features"],
            "device": s["device"],
            "progress": s["progress"],
            "image": f"{method}.exr",
            "interrupted": r.interrupted,
        }
        images[method] = r.image
        if r.interrupted:
            break
    return results, images


# ---------------------------------------------------------------------------------------------
# inset


def _window_sums(score: np.ndarray, side: int) -> np.ndarray:
    """Sum of `score` over every side x side window, indexed by its top-left corner."""
    c = np.zeros((score.shape[0] + 1, score.shape[1] + 1))
    c[1:, 1:] = np.cumsum(np.cumsum(score, axis=0), axis=1)
    return c[side:, side:] - c[:-side, side:] - c[side:, :-side] + c[:-side, :-side]


def _luminance(img: np.ndarray) -> np.ndarray:
    return np.asarray(img, np.float64) @ LUMINANCE


def choose_inset(reference: np.ndarray, images: list[np.ndarray], caustic: np.ndarray | None = None) -> dict:
    """The inset window (module docstring): {x, y, size, rule}."""
    h, w = reference.shape[:2]
    side = min(h, w, max(MIN_INSET, round(min(h, w) * INSET_FRACTION)))
    ref = reference.astype(np.float64)
    has_caustic = caustic is not None and np.isfinite(caustic).all() and float(caustic.max()) > 0.0
    score = np.zeros((h, w))
    rule = "top-left corner (nothing to choose by)"
    if images:
        err = np.mean([((np.asarray(i, np.float64) - ref) ** 2 / (ref**2 + RELMSE_EPS)).sum(axis=2) for i in images], axis=0)
        err = np.nan_to_num(err, nan=0.0, posinf=0.0)
        score = np.minimum(err, np.quantile(err, ERROR_CLIP_QUANTILE))
        rule = "largest relative squared error of the methods"
        if has_caustic:
            ref_lum = _luminance(ref)
            frac = np.clip(_luminance(caustic) / np.maximum(ref_lum, 1e-12), 0.0, 1.0) * (ref_lum > 0.0)
            score = score * frac
            rule += ", weighted by the reference's caustic fraction"
    if has_caustic and not score.max() > 0.0:
        score = _luminance(caustic)
        rule = "brightest window of the reference's caustics layer"
    sums = _window_sums(score, side)
    y, x = np.unravel_index(int(np.argmax(sums)), sums.shape)
    return {"x": int(x), "y": int(y), "size": int(side), "rule": rule}


def trimmed_rmse(image: np.ndarray, reference: np.ndarray, fraction: float = TRIM_FRACTION) -> float:
    """RMSE over the pixels left after dropping the `fraction` with the largest squared error."""
    d = ((np.asarray(image, np.float64) - np.asarray(reference, np.float64)) ** 2).sum(axis=2).ravel()
    keep = len(d) - int(fraction * len(d))
    kept = np.partition(d, keep - 1)[:keep] if keep < len(d) else d
    return float(np.sqrt(kept.sum() / (keep * image.shape[2])))


# ---------------------------------------------------------------------------------------------
# figures


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")  # files only: no display needed
    import matplotlib.pyplot as plt

    return plt


def plot_error_vs_time(path, results: dict, title: str, noise_floor: float | None = None) -> None:
    """RMSE against render time, log-log, one curve per method (its last point is the final RMSE)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.0, 4.2), dpi=FIGURE_DPI)
    for method, r in results.items():
        t = [p["time_s"] for p in r["progress"]]
        e = [p["rmse"] for p in r["progress"]]
        ax.loglog(t, e, marker="o", markersize=3.5, label=f"{method} ({r['spp']} spp)")
    if noise_floor is not None and np.isfinite(noise_floor) and noise_floor > 0.0:
        ax.axhline(noise_floor, color="gray", linestyle=":", linewidth=1.0, label="reference noise")
    ax.set_xlabel("render time (s)")
    ax.set_ylabel("RMSE")
    ax.set_title(title, fontsize=9)
    ax.grid(True, which="both", linewidth=0.3, alpha=0.5)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_grid(path, reference: np.ndarray, images: dict, results: dict, inset: dict, exposure: float, reference_label: str) -> None:
    """Reference and methods side by side (top), their insets below, spp and RMSE under each."""
    from matplotlib.patches import Rectangle

    plt = _pyplot()
    h, w = reference.shape[:2]
    cols = [("reference", reference, reference_label)] + [
        (m, images[m], f"{results[m]['spp']} spp, RMSE {results[m]['rmse']:.3g}") for m in images
    ]
    n = len(cols)
    aspect = h / w
    fig, axes = plt.subplots(
        2, n, figsize=(COLUMN_INCHES * n, COLUMN_INCHES * (aspect + 1.0) + 0.9), dpi=FIGURE_DPI,
        gridspec_kw={"height_ratios": [aspect, 1.0]}, squeeze=False,
    )
    x, y, s = inset["x"], inset["y"], inset["size"]
    for j, (name, img, label) in enumerate(cols):
        shown = tonemap(img, exposure)
        top, bottom = axes[0, j], axes[1, j]
        top.imshow(shown, interpolation="nearest")
        top.add_patch(Rectangle((x - 0.5, y - 0.5), s, s, fill=False, edgecolor="#ff3b30", linewidth=1.0))
        top.set_title(name, fontsize=9)
        bottom.imshow(shown[y : y + s, x : x + s], interpolation="nearest")
        bottom.set_xlabel(label, fontsize=8)
        for ax in (top, bottom):
            ax.set_xticks([])
            ax.set_yticks([])
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


# ---------------------------------------------------------------------------------------------
# command


def _reference_label(meta: dict | None) -> str:
    if not meta:
        return "reference"
    parts = [str(meta[k]) for k in ("method",) if k in meta]
    if "spp" in meta:
        parts.append(f"{meta['spp']} spp")
    return ", ".join(parts) or "reference"


def cmd_compare(args) -> int:
    methods = parse_methods(args.methods)
    if not (args.time > 0 and np.isfinite(args.time)):
        raise InputError(f"--time: {args.time} is not a positive number of seconds")
    if not Path(args.reference).is_file():
        raise InputError(f"--reference: {args.reference}: no such file")
    if args.width is None and args.height is None:
        # No size asked for: the render takes the reference's.
        h, w = read_image(args.reference).shape[:2]
        args.width, args.height = w, h
    scene = load_scene_from_args(args)
    for warning in scene.warnings:
        print(f"causticl: warning: {warning}", file=sys.stderr)
    ref, caustic, meta = read_reference(args.reference, scene.width, scene.height)
    if meta and str(meta.get("seed")) == str(args.seed) and meta.get("method") in methods:
        print(
            f"causticl: warning: the reference is a {meta['method']} render with seed {args.seed}, the seed of this "
            f"comparison: that method shares its samples with the reference (use another --seed)",
            file=sys.stderr,
        )
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    log = (lambda msg: None) if args.quiet else (lambda msg: print(f"compare: {msg}", file=sys.stderr))
    results, images = compare(scene, ref, args.time, methods, device=args.device, seed=args.seed, progress=not args.quiet, log=log)

    for method, img in images.items():
        r = results[method]
        write_image(out / r["image"], img, metadata={"method": method, "spp": r["spp"], "time_s": r["time_s"], "seed": args.seed, "scene": scene.name, "version": __version__})
    inset = choose_inset(ref, list(images.values()), caustic)
    device = next(iter(results.values()))["device"] if results else None
    summary = {
        "scene": scene.name,
        "width": scene.width,
        "height": scene.height,
        "time_budget_s": args.time,
        "seed": args.seed,
        "trim_fraction": TRIM_FRACTION,
        "device": device,
        "version": __version__,
        "reference": {"path": str(args.reference), "meta": meta},
        "inset": inset,
        "methods": results,
    }
    write_json(out / "results.json", summary)
    noise = meta.get("noise_rmse") if meta else None
    title = f"{scene.name} {scene.width}x{scene.height}, {args.time:g} s per method, {device['name'] if device else ''}"
    plot_error_vs_time(out / "error_vs_time.png", results, title, float(noise) if noise is not None else None)
    plot_grid(out / "grid.png", ref, images, results, inset, args.exposure, _reference_label(meta))
    if not args.quiet:
        for method, r in results.items():
            it = f", {r['newton_iterations_mean']:.2f} Newton iterations/walk" if r["newton_iterations_mean"] is not None else ""
            print(
                f"{method:>13}: {r['spp']:>6} spp in {r['time_s']:.2f} s, RMSE {r['rmse']:.4g} ({r['rmse_trimmed']:.4g} without the worst "
                f"{TRIM_FRACTION:.1%} of pixels), relMSE {r['relmse']:.4g}{it}",
                file=sys.stderr,
            )
        print(f"wrote {out}/results.json, error_vs_time.png, grid.png", file=sys.stderr)
    interrupted = any(r["interrupted"] for r in results.values()) or len(results) < len(methods)
    return EXIT_INTERRUPTED if interrupted else EXIT_OK
