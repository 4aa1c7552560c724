"""References for the built-in scenes, and the validation ladder that makes them trustworthy
(docs/equal-time.md describes the protocol).

    python bench/make_references.py [SCENE ...] [--time 300] [--quick] [--out references]
                                    [--device SPEC] [--chunks K] [--no-ladder | --ladder-only]

References: each scene at its bench resolution (report.BENCH_RESOLUTION; the small test scenes
at their files' size), rendered by report.reference_method (PT where it converges, else
unbiased SMS; the table there says why per scene) for --time seconds (build excluded), split
into --chunks independent renders with their own seeds so that the reference's own noise can be
estimated from their spread (noise_rmse in the JSON: the floor under any RMSE measured against
it). Writes OUT/<scene>.exr (RGB and a `caustics` layer, which `causticl compare` uses to place
its inset) and OUT/<scene>.json describing how it was made. Animated scenes (sequences) get no
still reference.

The ladder, printed and written to OUT/ladder.json:
  (1) causticl PT against Mitsuba 3 PT (scalar_rgb) on the XML test scenes;
  (2) unbiased SMS against causticl PT where PT converges (test scenes with specular casters);
  (3) unbiased SMS then serves as the reference where PT cannot converge: trusted when (1) and
      (2) agree everywhere.
Each comparison is report.agreement: independent runs of both, a per-block z-test whose
tolerance is the runs' own spread, Bonferroni-corrected, plus equal image means.
"""

from __future__ import annotations

import argparse
import datetime
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from causticl import __version__
from causticl.commands.report import (
    BENCH_RESOLUTION,
    REFERENCE_SEED,
    agreement,
    combine_runs,
    reference_method,
    render_mitsuba,
    write_json,
    write_reference_meta,
)
from causticl.imageio import write_image
from causticl.opencl.device import select_devices
from causticl.paths import package_data_dir
from causticl.rendering.engine import open_session, render, run_passes
from causticl.scene import load_scene, scenes

DEFAULT_TIME = 300.0
QUICK_TIME = 4.0
DEFAULT_CHUNKS = 4  # independent parts of a reference: enough spread to estimate its noise
QUICK_CHUNKS = 2
# Ladder runs start from seeds far from the references' and from each other.
LADDER_SEED_CAUSTICL = 1000
LADDER_SEED_MITSUBA = 0
LADDER_SEED_SMS = 3000


@dataclass(frozen=True)
class Ladder:
    width: int
    height: int
    runs: int
    pt_spp: int  # causticl and Mitsuba PT in step (1), causticl PT in step (2)
    sms_spp: int
    sms_scenes: tuple[str, ...]


# Full: the sizes and counts of tests/integrators/test_pt_mitsuba.py and tests/integrators/test_sms_statistics.py.
LADDER_FULL = Ladder(64, 48, runs=8, pt_spp=256, sms_spp=32, sms_scenes=("gold-ring", "rough-plane", "glass-sphere"))
LADDER_QUICK = Ladder(32, 24, runs=6, pt_spp=64, sms_spp=8, sms_scenes=("gold-ring", "rough-plane"))


def xml_test_scenes() -> list[str]:
    """Built-in scenes given as Mitsuba XML: the ones Mitsuba 3 can render too."""
    folder = package_data_dir("scenes")
    return sorted(p.stem for p in folder.glob("*.xml"))


def ladder_size(name: str, ladder: Ladder) -> tuple[int, int]:
    """Square scenes (an XML `res` parameter) are rendered at height x height."""
    text = (package_data_dir("scenes") / f"{name}.xml").read_text()
    return (ladder.height, ladder.height) if 'name="res"' in text else (ladder.width, ladder.height)


def _fmt_agreement(a: dict) -> str:
    verdict = "agree" if a["agree"] else "DISAGREE"
    return (
        f"max|z| {a['max_abs_z']:.2f} vs threshold {a['threshold']:.2f} over {a['blocks']} blocks; "
        f"means {a['mean_a']:.5f} / {a['mean_b']:.5f} (se {a['mean_se']:.2g}): {verdict}"
    )


def run_ladder(ladder: Ladder, device, log) -> dict:
    out = {"settings": asdict(ladder), "pt_vs_mitsuba": {}, "sms_vs_pt": {}}
    log(f"ladder (1): causticl PT vs Mitsuba 3 PT, {ladder.runs} runs x {ladder.pt_spp} spp each")
    pt_runs: dict[str, list[np.ndarray]] = {}
    for name in xml_test_scenes():
        w, h = ladder_size(name, ladder)
        path = package_data_dir("scenes") / f"{name}.xml"
        scene = load_scene(name, width=w, height=h)
        t0 = time.perf_counter()
        ours = [render(scene, method="pt", spp=ladder.pt_spp, seed=LADDER_SEED_CAUSTICL + k, device=device, progress=False).image for k in range(ladder.runs)]
        theirs = [render_mitsuba(path, ladder.pt_spp, LADDER_SEED_MITSUBA + k, w, h) for k in range(ladder.runs)]
        a = agreement(ours, theirs)
        a.update(width=w, height=h, seconds=time.perf_counter() - t0)
        out["pt_vs_mitsuba"][name] = a
        pt_runs[name] = ours
        log(f"  {name:<13} {w}x{h}: {_fmt_agreement(a)}")
    log(f"ladder (2): unbiased SMS ({ladder.sms_spp} spp) vs causticl PT ({ladder.pt_spp} spp) where PT converges")
    for name in ladder.sms_scenes:
        w, h = ladder_size(name, ladder)
        scene = load_scene(name, width=w, height=h)
        t0 = time.perf_counter()
        sms = [render(scene, method="sms-unbiased", spp=ladder.sms_spp, seed=LADDER_SEED_SMS + k, device=device, progress=False) for k in range(ladder.runs)]
        a = agreement([r.image for r in sms], pt_runs[name])
        a.update(width=w, height=h, seconds=time.perf_counter() - t0, sms_successes=sum(r.stats["manifold"]["successes"] for r in sms))
        out["sms_vs_pt"][name] = a
        log(f"  {name:<13} {w}x{h}: {_fmt_agreement(a)}")
    ok1 = all(a["agree"] for a in out["pt_vs_mitsuba"].values())
    ok2 = all(a["agree"] for a in out["sms_vs_pt"].values())
    out["sms_trusted"] = bool(ok1 and ok2)
    log(
        "ladder (3): unbiased SMS is the reference where PT cannot converge: "
        + ("trusted, (1) and (2) agree on every scene" if out["sms_trusted"] else "NOT trusted, see the disagreements above")
    )
    return out


def make_reference(name: str, budget: float, chunks: int, out_dir: Path, device, ladder: dict | None, log) -> dict | None:
    scene = load_scene(name)
    if scene.animation:
        log(f"{name}: animated (a sequence scene): no still reference")
        return None
    w, h = BENCH_RESOLUTION.get(name, (scene.width, scene.height))
    scene = load_scene(name, width=w, height=h)
    method, why = reference_method(scene)
    log(f"{name}: {method} at {w}x{h} for {budget:g} s in {chunks} parts ({why})")
    sess = open_session(scene, method, device, caustics_layer=True)
    images, caustics, spps, seeds, times, nonfinite = [], [], [], [], [], 0
    for k in range(chunks):
        seed = REFERENCE_SEED + k
        r = run_passes(sess, time=budget / chunks, seed=seed, progress=False)
        images.append(r.image)
        caustics.append(r.caustic)
        spps.append(r.stats["spp"])
        seeds.append(seed)
        times.append(r.stats["time_s"])
        nonfinite += r.stats["nonfinite_samples"]
        if r.interrupted:
            raise KeyboardInterrupt
    image, noise = combine_runs(images, spps)
    caustic, _ = combine_runs(caustics, spps)
    exr = out_dir / f"{name}.exr"
    meta = {
        "scene": name,
        "width": w,
        "height": h,
        "method": method,
        "why": why,
        "spp": int(sum(spps)),
        "time_s": float(sum(times)),
        "time_budget_s": budget,
        "build_s": sess.built.build_s,
        "parts": [{"seed": s, "spp": n, "time_s": t} for s, n, t in zip(seeds, spps, times)],
        "seed": seeds[0],
        "device": r.stats["device"],
        "version": __version__,
        "features": r.stats["features"],
        "nonfinite_samples": nonfinite,
        # The reference's own noise: the RMSE it has against the exact image, estimated from
        # the spread of its parts; an RMSE measured against it cannot fall below about this.
        "noise_rmse": noise,
        "rms": float(np.sqrt(np.mean(image.astype(np.float64) ** 2))),
        "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "ladder": _ladder_entry(name, method, ladder),
    }
    write_image(exr, image, metadata={k: meta[k] for k in ("scene", "method", "spp", "time_s", "seed", "version")}, layers={"caustics": caustic})
    write_reference_meta(exr, meta)
    log(f"  -> {exr}: {meta['spp']} spp in {meta['time_s']:.1f} s, noise RMSE {noise:.3g} (image RMS {meta['rms']:.3g})")
    return meta


def _ladder_entry(name: str, method: str, ladder: dict | None) -> dict | None:
    if ladder is None:
        return None
    entry = {}
    if name in ladder["pt_vs_mitsuba"]:
        entry["pt_vs_mitsuba"] = ladder["pt_vs_mitsuba"][name]
    if name in ladder["sms_vs_pt"]:
        entry["sms_vs_pt"] = ladder["sms_vs_pt"][name]
    if method == "sms-unbiased":
        entry["step3"] = {"sms_validated_on": sorted(ladder["sms_vs_pt"]), "sms_trusted": ladder["sms_trusted"]}
    return entry


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("scenes", nargs="*", help="built-in scenes (default: all still scenes)")
    p.add_argument("--time", type=float, help=f"seconds per reference (default {DEFAULT_TIME:g}; {QUICK_TIME:g} with --quick)")
    p.add_argument("--quick", action="store_true", help="a few seconds per reference, a small ladder")
    p.add_argument("--chunks", type=int, help=f"independent parts per reference (default {DEFAULT_CHUNKS}; {QUICK_CHUNKS} with --quick)")
    p.add_argument("--out", default="references", help="output folder (default references/)")
    p.add_argument("--device", help="causticl --device spec (one device)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--no-ladder", action="store_true", help="skip the validation ladder")
    g.add_argument("--ladder-only", action="store_true", help="only the validation ladder")
    args = p.parse_args(argv)
    budget = args.time if args.time else (QUICK_TIME if args.quick else DEFAULT_TIME)
    chunks = args.chunks or (QUICK_CHUNKS if args.quick else DEFAULT_CHUNKS)
    if chunks < 2:
        p.error("--chunks: at least 2 (the reference's noise is estimated from their spread)")
    names = args.scenes or scenes()
    unknown = sorted(set(names) - set(scenes()))
    if unknown:
        p.error(f"unknown scenes: {', '.join(unknown)} (built-in: {', '.join(scenes())})")
    device = select_devices(args.device)[0]
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)

    def log(msg):
        print(msg, flush=True)

    log(f"device: {device.spec} {device.name}")
    ladder = None
    if not args.no_ladder:
        ladder = run_ladder(LADDER_QUICK if args.quick else LADDER_FULL, device, log)
        ladder.update(device=device.stats_info(), version=__version__, quick=args.quick)
        write_json(out_dir / "ladder.json", ladder)
    if args.ladder_only:
        return 0 if ladder["sms_trusted"] else 1
    made = []
    for name in names:
        meta = make_reference(name, budget, chunks, out_dir, device, ladder, log)
        if meta is not None:
            made.append(meta)
    log("")
    log(f"{'scene':<18} {'method':<13} {'size':>9} {'spp':>7} {'time':>7} {'noise RMSE':>10} {'rel. noise':>10}")
    for m in made:
        log(f"{m['scene']:<18} {m['method']:<13} {m['width']:>4}x{m['height']:<4} {m['spp']:>7} {m['time_s']:>6.1f}s {m['noise_rmse']:>10.3g} {m['noise_rmse'] / max(m['rms'], 1e-30):>10.3g}")
    return 0 if ladder is None or ladder["sms_trusted"] else 1


if __name__ == "__main__":
    sys.exit(main())
