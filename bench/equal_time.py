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

    python bench/equal_time.py [--time 60] [--scenes ring,plane,sphere,slab] [--sweep sphere,slab]
"""

from __future__ import annotations

import argparse

from common import BENCH_SIZE, print_table, reference, reference_noise, rmse_without_reference_noise, write_json

from causticl.compare import trimmed_rmse
from causticl.engine import render
from causticl.film import rmse
from causticl.scene import load_scene


def run(scene, method, seconds, ref, noise=0.0, ref_caustic=None, **overrides):
    for k, v in overrides.items():
        setattr(scene.reuse, k, v)
    r = render(scene, method=method, time=seconds, reference=ref, progress=False, caustics_layer=ref_caustic is not None)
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--time", type=float, default=60.0, help="seconds per method")
    ap.add_argument("--scenes", default="ring,plane,sphere,slab,plane-rough")
    ap.add_argument("--sweep", default="sphere,slab", help="scenes for the reuse-size sweep")
    ap.add_argument("--json", help="write the results here")
    args = ap.parse_args()
    results = {"time_s": args.time, "equal_time": {}, "sweep": {}}
    for name in [s for s in args.scenes.split(",") if s]:
        size = BENCH_SIZE[name]
        ref, noise, ref_caustic = reference(name, size), reference_noise(name), reference(name, size, "caustics")
        rows = []
        for method in ("pt", "sms", "reuse"):
            rows.append(run(load_scene(name, width=size[0], height=size[1]), method, args.time, ref, noise, ref_caustic))
        by = {r["method"]: r for r in rows}
        for r in rows:
            r["vs sms"] = r["rmse"] / by["sms"]["rmse"]
            r["trimmed vs sms"] = r["rmse trimmed"] / by["sms"]["rmse trimmed"]
            r["caustic vs sms"] = r["caustic rmse"] / by["sms"]["caustic rmse"]
        print(f"\n{name} ({size[0]}x{size[1]}, {args.time:g} s each; reference noise RMSE {noise:.4g})")
        print_table(rows, ["method", "spp", "time_s", "rmse", "rmse-ref noise", "rmse trimmed", "caustic rmse", "relmse", "vs sms", "trimmed vs sms", "caustic vs sms", "paths", "iterations"])
        results["equal_time"][name] = rows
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
