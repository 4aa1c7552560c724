"""Path tracing against Mitsuba 3 `scalar_rgb` on a suite of XML scenes, one per emitter and BSDF
family causticl supports (the four scenes of scenes/, tests/data/sphere-light-mirror.xml and
bench/parity/), all measured side by side in one run:

- variance parity: the RMSE of each renderer at the same spp against one long Mitsuba
  reference, over several independent runs, and their ratio (causticl / Mitsuba) with a
  bootstrap interval over the runs; the reference's own variance (estimated from Mitsuba's runs)
  is taken out of both. The suite passes when every ratio is at most 1.1.
- throughput: samples per second of each renderer at that spp (both on all cores);
- the MSE ratio Mitsuba / causticl at equal time that these imply (the throughput ratio over
  the squared RMSE ratio: the error is variance, so MSE falls as 1 / samples); the goal is at
  least 2;
- with --time T: the MSE of each after T seconds of one run (seed 7), measured directly, the
  reference's variance taken out (--ref-spp well above what either reaches in T, or that
  estimate dominates); and the ratio the spp each reached in T implies with the variances of
  the runs above.

    python bench/pt_throughput.py [--spp 64] [--runs 32] [--ref-spp 8192] [--size 64] [--time 0]
        [--scenes box,disk-plastic,...]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from common import BOOTSTRAP, REPO, print_table

from causticl.commands.report import load_mitsuba, render_mitsuba
from causticl.imageio import write_image
from causticl.rendering.engine import render
from causticl.scene import load_scene

PARITY = REPO / "bench" / "parity"
SUITE = {
    "box": REPO / "scenes" / "box.xml",
    "gold-ring": REPO / "scenes" / "gold-ring.xml",
    "glass-sphere": REPO / "scenes" / "glass-sphere.xml",
    "rough-plane": REPO / "scenes" / "rough-plane.xml",
    "sphere-light-mirror": REPO / "tests" / "data" / "sphere-light-mirror.xml",
    **{p.stem: p for p in sorted(PARITY.glob("*.xml"))},
}
# The suite's acceptance bound on the RMSE ratio at equal spp.
PARITY_BOUND = 1.1
# Seeds far from the runs' own (1, 2, ...) so that no reference shares a sample stream with a run.
REFERENCE_SEED = 1_000_003
# Mitsuba's equal-time passes: short enough that the budget is met within a pass.
MITSUBA_PASS_SPP = 16


def write_assets(folder: Path = PARITY) -> None:
    """The image files the parity scenes name, written where they are missing: sky.exr (a
    lat-long sky gradient with a small bright sun, which importance sampling must find) and
    bumps.png (a height field of smooth bumps for the bump-mapped floor)."""
    sky = folder / "sky.exr"
    if not sky.exists():
        h, w = 64, 128
        theta = (np.arange(h) + 0.5) / h * np.pi
        phi = (np.arange(w) + 0.5) / w * 2 * np.pi
        up = np.clip(np.cos(theta), 0.0, None)[:, None, None]
        img = np.broadcast_to(0.15 + 0.6 * up * np.array([0.35, 0.55, 1.0]), (h, w, 3)).copy()
        sun = (np.abs(theta - 0.6)[:, None] < 0.06) & (np.abs(phi - 2.0)[None, :] < 0.06)
        img[sun] = (400.0, 360.0, 300.0)
        write_image(sky, img.astype(np.float32))
    bumps = folder / "bumps.png"
    if not bumps.exists():
        import OpenImageIO as oiio

        u = (np.arange(64) + 0.5) / 64 * 2 * np.pi
        hf = 0.5 + 0.25 * (np.sin(4 * u)[:, None] + np.sin(3 * u)[None, :])
        out = oiio.ImageOutput.create(str(bumps))
        out.open(str(bumps), oiio.ImageSpec(64, 64, 1, "uint8"))
        out.write_image((hf * 255).round().astype(np.uint8)[..., None])
        out.close()


def size_of(path: Path, width: int) -> tuple[int, int]:
    """The render size: square for a square scene (a `res` parameter), else 4:3."""
    return (width, width) if '"res"' in path.read_text() else (width, width * 3 // 4)


def ratio_interval(a: np.ndarray, b: np.ndarray, noise: float, rng) -> tuple[float, float]:
    """5th and 95th percentiles of sqrt((mean a - noise) / (mean b - noise)) over bootstrap
    resamples of the runs (a and b resampled independently: the runs are independent)."""
    ia = rng.integers(0, len(a), (BOOTSTRAP, len(a)))
    ib = rng.integers(0, len(b), (BOOTSTRAP, len(b)))
    ma = np.maximum(a[ia].mean(axis=1) - noise, 0.0)
    mb = np.maximum(b[ib].mean(axis=1) - noise, 1e-300)
    r = np.sqrt(ma / mb)
    return float(np.percentile(r, 5)), float(np.percentile(r, 95))


def mi_render(scene, seed: int, spp: int):
    import mitsuba as mi

    return mi.render(scene, seed=seed, spp=spp)


def parity(path: Path, w: int, h: int, spp: int, runs: int, ref_spp: int) -> dict:
    """Equal-spp RMSE of both renderers against a long Mitsuba reference, and throughput."""
    ref = render_mitsuba(path, ref_spp, REFERENCE_SEED, w, h)
    scene = load_scene(path, width=w, height=h)
    render(scene, method="pt", spp=1, progress=False)  # the build and first launch, outside the timing
    ms = load_mitsuba(path, spp, w, h)
    ours, theirs, t_ours, t_theirs = [], [], 0.0, 0.0
    # Each renderer's time is its rendering alone, after its scene is loaded and built.
    for k in range(runs):
        r = render(scene, method="pt", spp=spp, seed=k + 1, progress=False)
        t_ours += r.stats["time_s"]
        ours.append(np.asarray(r.image, np.float64)[..., :3])
        t = time.perf_counter()
        theirs.append(np.array(mi_render(ms, seed=k + 1, spp=spp), dtype=np.float64)[..., :3])
        t_theirs += time.perf_counter() - t
    mse = lambda x: float(np.mean((x - ref) ** 2))  # noqa: E731
    a = np.array([mse(x) for x in ours])
    b = np.array([mse(x) for x in theirs])
    # Both MSEs hold the reference's variance: Mitsuba's per-pixel variance across its runs,
    # scaled from `spp` to `ref_spp` samples.
    noise = float(np.mean(np.var(np.stack(theirs), axis=0, ddof=1))) * spp / ref_spp
    lo, hi = ratio_interval(a, b, noise, np.random.default_rng(0))
    n = w * h * spp * runs
    means = np.array([x.mean() for x in ours])
    return {
        "mean ratio": float(means.mean() / ref.mean()),
        "mean se": float(means.std(ddof=1) / np.sqrt(runs) / ref.mean()),
        "causticl rmse": float(np.sqrt(max(a.mean() - noise, 0.0))),
        "mitsuba rmse": float(np.sqrt(max(b.mean() - noise, 0.0))),
        "rmse ratio": float(np.sqrt(max(a.mean() - noise, 0.0) / max(b.mean() - noise, 1e-300))),
        "5%": lo,
        "95%": hi,
        "ref share": noise / max(b.mean(), 1e-300),
        "_noise": noise,
        "causticl Ms/s": n / t_ours / 1e6,
        "mitsuba Ms/s": n / t_theirs / 1e6,
        "equal-time mse mitsuba/causticl": (t_theirs / t_ours) * max(b.mean() - noise, 1e-300) / max(a.mean() - noise, 1e-300),
        "_ref": ref,
    }


def equal_time(path: Path, w: int, h: int, seconds: float, ref: np.ndarray, noise: float) -> dict:
    """MSE of each renderer after `seconds` (causticl's time budget; Mitsuba's independent
    passes until the time is spent), the reference's variance `noise` taken out of both: after
    thousands of samples it is most of what either differs from the reference by."""
    scene = load_scene(path, width=w, height=h)
    ours = render(scene, method="pt", time=seconds, seed=7, progress=False)
    ms = load_mitsuba(path, MITSUBA_PASS_SPP, w, h)
    acc, k, t0 = None, 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        img = np.array(mi_render(ms, seed=5000 + k, spp=MITSUBA_PASS_SPP), dtype=np.float64)[..., :3]
        acc = img if acc is None else acc + img
        k += 1
    mse_ours = max(float(np.mean((np.asarray(ours.image, np.float64)[..., :3] - ref) ** 2)) - noise, 1e-300)
    mse_mi = max(float(np.mean((acc / k - ref) ** 2)) - noise, 0.0)
    return {
        f"causticl spp@{seconds:g}s": ours.stats["spp"],
        f"mitsuba spp@{seconds:g}s": k * MITSUBA_PASS_SPP,
        f"mse mitsuba/causticl@{seconds:g}s": mse_mi / mse_ours,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("--runs", type=int, default=32, help="independent runs of each renderer")
    ap.add_argument("--ref-spp", type=int, default=8192)
    ap.add_argument("--size", type=int, default=64, help="image width (height follows: square or 4:3)")
    ap.add_argument("--time", type=float, default=0.0, help="equal-time budget per renderer (0: skip)")
    ap.add_argument("--scenes", default=",".join(SUITE))
    args = ap.parse_args(argv)
    if args.runs < 2:
        ap.error("--runs must be at least 2 (the reference's variance is estimated from the runs)")
    unknown = [s for s in args.scenes.split(",") if s not in SUITE]
    if unknown:
        ap.error(f"--scenes: unknown {', '.join(unknown)} (the suite: {', '.join(SUITE)})")
    write_assets()
    rows = []
    for name in args.scenes.split(","):
        path = SUITE[name]
        w, h = size_of(path, args.size)
        row = {"scene": name, **parity(path, w, h, args.spp, args.runs, args.ref_spp)}
        ref, noise = row.pop("_ref"), row.pop("_noise")
        if args.time > 0:
            row.update(equal_time(path, w, h, args.time, ref, noise))
            # The spp each reached in T seconds with the variances of the 32 runs: the equal-time
            # MSE ratio without the scatter of one run's rare bright samples.
            spp_ratio = row[f"causticl spp@{args.time:g}s"] / row[f"mitsuba spp@{args.time:g}s"]
            row[f"mse mitsuba/causticl@{args.time:g}s from spp"] = spp_ratio / row["rmse ratio"] ** 2
        row["pass"] = "yes" if row["rmse ratio"] <= PARITY_BOUND else "NO"
        rows.append(row)
        print_table([row], list(row))
        sys.stdout.flush()
    print(f"\nPT at {args.spp} spp x {args.runs} runs, {args.size} wide; reference: Mitsuba 3 scalar_rgb at {args.ref_spp} spp; "
          f"rmse ratio = causticl / Mitsuba with the reference's variance (ref share of Mitsuba's MSE) removed, "
          f"5%/95%: bootstrap over the runs; bound {PARITY_BOUND}")
    print_table(rows, list(rows[0]))
    return 0 if all(r["pass"] == "yes" for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
