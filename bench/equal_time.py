"""Equal-time comparison at the design's bench resolutions: pt, sms and reuse each get the same
wall time on the same device, one after another in one run; RMSE and relMSE against the
reference (bench/make_references.py), spp reached, and the ratio RMSE(reuse) / RMSE(sms).
RMSE against the reference, also without the reference's own noise (its variance subtracted),
trimmed (the worst 0.1% of pixels left out: near a caustic's fold or focus the geometry term is
unbounded, and single samples there, in every SMS variant and in the reference, otherwise carry
most of the squared error), and on the caustics layer alone (light that reached a diffuse vertex
through specular casters: the part the methods estimate differently), against the reference's
caustics layer. Then a reuse-size sweep (1, 2, 4, 8) as in the paper's Figure 9: admissible
paths found and RMSE per size.

With --seeds K every method renders K times (seeds 0..K-1, the methods interleaved so that a
change in the machine's load falls on all of them). The errors are then pooled: the RMSE over the
K images together, sqrt(mean of their MSEs), which estimates the method's expected error where a
single run's RMSE is decided by whether a rare fold sample landed in it. The median over seeds
and every seed's RMSE are printed beside it.

    python bench/equal_time.py [--time 60] [--scenes ring,plane,sphere,slab] [--sweep sphere,slab] [--seeds 1]
"""

from __future__ import annotations

import argparse

import numpy as np
from common import BENCH_SIZE, print_table, reference, reference_noise, rmse_without_reference_noise, write_json

from causticl.commands.compare import trimmed_rmse
from causticl.rendering.engine import render
from causticl.rendering.film import rmse
from causticl.scene import load_scene


def run(scene, method, seconds, ref, noise=0.0, ref_caustic=None, seed=0, **overrides):
    for k, v in overrides.items():
        setattr(scene.reuse, k, v)
    r = render(scene, method=method, time=seconds, seed=seed, reference=ref, progress=False, caustics_layer=ref_caustic is not None)
    s = r.stats
    return {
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--time", type=float, default=60.0, help="seconds per method")
    ap.add_argument("--scenes", default="ring,plane,sphere,slab,plane-rough")
    ap.add_argument("--sweep", default="sphere,slab", help="scenes for the reuse-size sweep")
    ap.add_argument("--seeds", type=int, default=1, help="renders per method (seeds 0..K-1), errors pooled")
    ap.add_argument("--json", help="write the results here")
    args = ap.parse_args()
    results = {"time_s": args.time, "equal_time": {}, "sweep": {}}
    for name in [s for s in args.scenes.split(",") if s]:
        size = BENCH_SIZE[name]
        ref, noise, ref_caustic = reference(name, size), reference_noise(name), reference(name, size, "caustics")
        methods = ("pt", "sms", "reuse")
        runs = {m: [] for m in methods}
        for seed in range(args.seeds):
            for method in methods:
                runs[method].append(run(load_scene(name, width=size[0], height=size[1]), method, args.time, ref, noise, ref_caustic, seed=seed))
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
        results["equal_time"][name] = {"pooled": rows, "runs": runs}
    for name in [s for s in args.sweep.split(",") if s]:
        size = BENCH_SIZE[name]
        ref, noise = reference(name, size), reference_noise(name)
        rows = []
        for n in (1, 2, 4, 8):
            r = run(load_scene(name, width=size[0], height=size[1]), "reuse", args.time, ref, noise, size=n)
            r["size"] = f"{n}x{n}"
            rows.append(r)
        print(f"\nreuse-size sweep on {name} ({args.time:g} s each)")
        print_table(rows, ["size", "spp", "rmse", "rmse-ref noise", "rmse trimmed", "relmse", "paths", "iterations"])
        results["sweep"][name] = rows
    if args.json:
        write_json(args.json, results)


if __name__ == "__main__":
    main()
