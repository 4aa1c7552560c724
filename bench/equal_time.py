"""Equal-time comparison at the bench resolutions (BENCH_SIZE in bench/common.py): pt, sms and
reuse each get the same wall time on the same device, one after another in one run; RMSE and relMSE
against the reference (bench/make_references.py), spp reached, and the ratio RMSE(reuse) /
RMSE(sms). RMSE against the reference, also without the reference's own noise (its variance
subtracted), trimmed (the worst 0.1% of pixels left out: near a caustic's fold or focus the
geometry term is unbounded, and single samples there, in every SMS variant and in the reference,
otherwise carry most of the squared error), and on the caustics layer alone (light that reached a
diffuse vertex through specular casters: the part the methods estimate differently), against the
reference's caustics layer. Then a reuse-size sweep (1, 2, 4, 8) as in the paper's Figure 9:
admissible paths found and RMSE per size.

With --seeds K every method renders K times (seeds 0..K-1, the methods interleaved so that a
change in the machine's load falls on all of them). The errors are then pooled: the RMSE over the
K images together, sqrt(mean of their MSEs), which estimates the method's expected error where a
single run's RMSE is decided by whether a rare fold sample landed in it. The median over seeds
and every seed's RMSE are printed beside it, and a bootstrap 90 % interval of the pooled ratio
RMSE(reuse) / RMSE(sms), resampling the seeds (a ratio counts as met only when its upper bound is).

Two references per scene: the unbiased, unclamped one (references/, bench/make_references.py;
or, where it is missing or at another size, an sms-unbiased render made here with --ref-spp),
and the clamped one (sms-unbiased with sms.clamp_geometry=true: what the clamped estimators
converge to, made here with --ref-spp), both cached under bench/results/. Each gets its table,
and each reference's own noise (RMSE, from the spread of its independent halves) is printed
beside the best method's error: it must be at most a third of it for the ranking to mean much.

With --sampler low-discrepancy every render, the references made here too, places its film
samples by a low-discrepancy sequence per pixel (render.sampler) instead of the scenes' own
independent ones.

    python bench/equal_time.py [--time 60] [--scenes ring-normalmapped,plane,sphere,slab,ring] [--sweep sphere,slab] [--seeds 5]
                               [--size WxH] [--ref-spp 4096] [--sampler low-discrepancy]
"""

from __future__ import annotations

import argparse

import numpy as np
from common import BENCH_SIZE, BOOTSTRAP, REFERENCES, RESULTS, print_table, reference, reference_noise, rmse_without_reference_noise, write_json

from causticl.commands.compare import trimmed_rmse
from causticl.rendering.engine import render
from causticl.rendering.film import rmse
from causticl.scene import load_scene
from causticl.scene.limits import SAMPLERS


# Settings every render of this run gets on top of the scene's own (--sampler).
SCENE_SETTINGS: dict = {}


def bench_scene(name: str, size: tuple[int, int], **settings):
    return load_scene(name, width=size[0], height=size[1], **SCENE_SETTINGS, **settings)


def made_reference(name: str, size: tuple[int, int], spp: int, clamp: bool) -> dict:
    """An sms-unbiased reference (clamp on or off) from two independent halves, cached under
    bench/results/: image, caustics layer and its noise RMSE (the halves' difference / 2)."""
    sampler = SCENE_SETTINGS.get("render.sampler")
    tag = f"_{sampler}" if sampler else ""
    path = RESULTS / f"eqt_ref_{name}_{size[0]}x{size[1]}_{spp}spp_{'clamped' if clamp else 'unclamped'}{tag}.npz"
    if not path.exists():
        halves = []
        for k in range(2):
            scene = bench_scene(name, size, **{"sms.clamp_geometry": clamp})
            halves.append(render(scene, method="sms-unbiased", spp=max(1, spp // 2), seed=5000 + k, progress=False, caustics_layer=True))
        RESULTS.mkdir(parents=True, exist_ok=True)
        np.savez(
            path,
            image=(halves[0].image + halves[1].image) / 2,
            caustic=(halves[0].caustic + halves[1].caustic) / 2,
            noise=rmse(halves[0].image, halves[1].image) / 2,
        )
    z = np.load(path)
    return {"image": z["image"], "caustic": z["caustic"], "noise": float(z["noise"]), "source": path.name}


def references(name: str, size: tuple[int, int], spp: int) -> dict:
    """{'unbiased': ..., 'clamped': ...}: each {image, caustic, noise, source}."""
    exr = REFERENCES / f"{name}.exr"
    if exr.exists() and size == BENCH_SIZE.get(name):
        unbiased = {"image": reference(name, size), "caustic": reference(name, size, "caustics"), "noise": reference_noise(name), "source": exr.name}
    else:
        unbiased = made_reference(name, size, spp, False)
    return {"unbiased": unbiased, "clamped": made_reference(name, size, spp, True)}


def run(scene, method, seconds, ref, noise=0.0, ref_caustic=None, seed=0, refs=None, **overrides):
    for k, v in overrides.items():
        setattr(scene.reuse, k, v)
    r = render(scene, method=method, time=seconds, seed=seed, reference=ref, progress=False, caustics_layer=ref_caustic is not None)
    s = r.stats
    against = {k: {"rmse": rmse(r.image, v["image"]), "caustic rmse": rmse(r.caustic, v["caustic"])} for k, v in (refs or {}).items()}
    return {
        "against": against,
        "method": method,
        "spp": s["spp"],
        "time_s": s["time_s"],
        "rmse": s["error"]["rmse"],
        "rmse-ref noise": rmse_without_reference_noise(s["error"]["rmse"], noise),
        "rmse trimmed": trimmed_rmse(r.image, ref),
        "caustic rmse": None if ref_caustic is None else rmse(r.caustic, ref_caustic),
        "relmse": s["error"]["relmse"],
        "paths": s.get("manifold", {}).get("solutions"),
        "iterations": s.get("manifold", {}).get("newton_iterations_mean"),
    }


POOLED = ("rmse", "rmse trimmed", "caustic rmse")


def pool(runs: list[dict], noise: float) -> dict:
    """One method's runs over several seeds: errors pooled as sqrt(mean MSE), counts averaged."""
    out = dict(runs[0])
    for key in POOLED:
        vals = [r[key] for r in runs if r[key] is not None]
        out[key] = float(np.sqrt(np.mean(np.square(vals)))) if vals else None
    for key in ("spp", "time_s", "relmse", "paths", "iterations"):
        vals = [r[key] for r in runs if r[key] is not None]
        out[key] = float(np.mean(vals)) if vals else None
    out["rmse-ref noise"] = rmse_without_reference_noise(out["rmse"], noise)
    out["median rmse"] = float(np.median([r["rmse"] for r in runs]))
    out["rmse per seed"] = " ".join(f"{r['rmse']:.3g}" for r in runs)
    out["seeds"] = len(runs)
    return out


def bootstrap_ratio(a: list[float], b: list[float], seed: int = 0) -> tuple[float, float]:
    """90 % interval of sqrt(mean a^2) / sqrt(mean b^2) (pooled RMSEs), resampling seed indices
    (the same for both: the methods render interleaved, seed by seed)."""
    a2, b2 = np.square(a), np.square(b)
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(a2), size=(BOOTSTRAP, len(a2)))
    ratios = np.sqrt(a2[idx].mean(axis=1) / b2[idx].mean(axis=1))
    lo, hi = np.percentile(ratios, [5, 95])
    return float(lo), float(hi)


def against_table(name: str, runs: dict, refs: dict, key: str) -> list[dict]:
    """The pooled errors of each method against the reference `key`, with the ratio's interval."""
    rows = []
    per = {m: [r["against"][key]["rmse"] for r in rs] for m, rs in runs.items()}
    per_c = {m: [r["against"][key]["caustic rmse"] for r in rs] for m, rs in runs.items()}
    for m in runs:
        rows.append(
            {
                "method": m,
                "pooled rmse": float(np.sqrt(np.mean(np.square(per[m])))),
                "median rmse": float(np.median(per[m])),
                "caustic rmse": float(np.sqrt(np.mean(np.square(per_c[m])))),
            }
        )
    by = {r["method"]: r for r in rows}
    for r in rows:
        r["vs sms"] = r["pooled rmse"] / by["sms"]["pooled rmse"]
    lo, hi = bootstrap_ratio(per["reuse"], per["sms"])
    by["reuse"]["90% interval"] = f"[{lo:.3g}, {hi:.3g}]"
    best = min(rows, key=lambda r: r["pooled rmse"])
    noise = refs[key]["noise"]
    print(f"\n{name} against the {key} reference ({refs[key]['source']}): its noise RMSE {noise:.4g}, "
          f"the best method's ({best['method']}) pooled RMSE {best['pooled rmse']:.4g}: ratio {noise / best['pooled rmse']:.3g} (at most 1/3 wanted)")
    print_table(rows, ["method", "pooled rmse", "median rmse", "caustic rmse", "vs sms", "90% interval"])
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--time", type=float, default=60.0, help="seconds per method")
    ap.add_argument("--scenes", default="ring-normalmapped,plane,sphere,slab,ring", help="the paper's four scenes (its Ring is the normal-mapped one), the smooth ring fifth")
    ap.add_argument("--sweep", default="sphere,slab", help="scenes for the reuse-size sweep")
    ap.add_argument("--seeds", type=int, default=5, help="renders per method (seeds 0..K-1), errors pooled")
    ap.add_argument("--size", help="WxH for every scene instead of the bench resolutions (smoke runs)")
    ap.add_argument("--ref-spp", type=int, default=4096, help="samples of the references made here")
    ap.add_argument("--sampler", choices=SAMPLERS, help="film samples of every render (render.sampler); default: each scene's own")
    ap.add_argument("--json", help="write the results here")
    args = ap.parse_args()
    if args.sampler:
        SCENE_SETTINGS["render.sampler"] = args.sampler
    results = {"time_s": args.time, "equal_time": {}, "sweep": {}}
    for name in [s for s in args.scenes.split(",") if s]:
        size = tuple(int(v) for v in args.size.lower().split("x")) if args.size else BENCH_SIZE[name]
        refs = references(name, size, args.ref_spp)
        ref, noise, ref_caustic = refs["unbiased"]["image"], refs["unbiased"]["noise"], refs["unbiased"]["caustic"]
        methods = ("pt", "sms", "reuse")
        runs = {m: [] for m in methods}
        for seed in range(args.seeds):
            for method in methods:
                runs[method].append(run(bench_scene(name, size), method, args.time, ref, noise, ref_caustic, seed=seed, refs=refs))
        rows = [pool(runs[m], noise) for m in methods]
        by = {r["method"]: r for r in rows}
        for r in rows:
            r["vs sms"] = r["rmse"] / by["sms"]["rmse"]
            r["trimmed vs sms"] = r["rmse trimmed"] / by["sms"]["rmse trimmed"]
            r["caustic vs sms"] = r["caustic rmse"] / by["sms"]["caustic rmse"]
        seeds = f", {args.seeds} seeds pooled" if args.seeds > 1 else ""
        print(f"\n{name} ({size[0]}x{size[1]}, {args.time:g} s each{seeds}; reference noise RMSE {noise:.4g})")
        columns = ["method", "spp", "time_s", "rmse", "rmse-ref noise", "rmse trimmed", "caustic rmse", "relmse", "vs sms", "trimmed vs sms", "caustic vs sms", "paths", "iterations"]
        print_table(rows, columns + (["median rmse", "rmse per seed"] if args.seeds > 1 else []))
        tables = {key: against_table(name, runs, refs, key) for key in refs} if args.seeds > 1 else {}
        results["equal_time"][name] = {"pooled": rows, "runs": runs, "against": tables}
    for name in [s for s in args.sweep.split(",") if s]:
        size = tuple(int(v) for v in args.size.lower().split("x")) if args.size else BENCH_SIZE[name]
        unbiased = references(name, size, args.ref_spp)["unbiased"]
        ref, noise = unbiased["image"], unbiased["noise"]
        rows = []
        for n in (1, 2, 4, 8):
            r = run(bench_scene(name, size), "reuse", args.time, ref, noise, size=n)
            r["size"] = f"{n}x{n}"
            rows.append(r)
        print(f"\nreuse-size sweep on {name} ({args.time:g} s each)")
        print_table(rows, ["size", "spp", "rmse", "rmse-ref noise", "rmse trimmed", "relmse", "paths", "iterations"])
        results["sweep"][name] = rows
    if args.json:
        write_json(args.json, results)


if __name__ == "__main__":
    main()
