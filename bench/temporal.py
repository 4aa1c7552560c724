"""Temporal reuse on the dynamic scenes (the paper's Figures 11 and 12): `moving-light` and
`deforming`, equal time per frame with and without temporal reuse, RMSE per frame against
per-frame references (sms-unbiased renders of each frame, made here and cached in references/).

    python bench/temporal.py [--frames 8] [--time 20] [--ref-time 120] [--scale 0.5]
"""

from __future__ import annotations

import argparse

import numpy as np
from common import BENCH_SIZE, REFERENCES, print_table, write_json

from causticl.compare import trimmed_rmse
from causticl.engine import render
from causticl.film import rmse
from causticl.imageio import read_image, write_image
from causticl.scene import load_scene
from causticl.sequence import render_sequence, scene_at


def frame_reference(name, scene, frame, seconds):
    path = REFERENCES / f"{name}_{scene.width}x{scene.height}_frame{frame:03d}.exr"
    if path.exists():
        return read_image(path)
    from causticl.sequence import frame_seed

    r = render(scene_at(scene, frame), method="sms-unbiased", time=seconds, seed=frame_seed(977, frame), progress=False)
    REFERENCES.mkdir(exist_ok=True)
    write_image(path, r.image, metadata={"method": "sms-unbiased", "spp": r.stats["spp"], "time_s": r.stats["time_s"]})
    return r.image


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--time", type=float, default=20.0, help="seconds per frame")
    ap.add_argument("--ref-time", type=float, default=120.0, help="seconds per reference frame")
    ap.add_argument("--scale", type=float, default=0.5, help="fraction of the bench resolution")
    ap.add_argument("--scenes", default="moving-light,deforming")
    ap.add_argument("--json")
    args = ap.parse_args()
    out = {}
    for name in args.scenes.split(","):
        w, h = BENCH_SIZE["plane"]
        sc = load_scene(name, width=int(w * args.scale), height=int(h * args.scale))
        refs = [frame_reference(name, sc, f, args.ref_time) for f in range(args.frames)]
        per = {}
        for temporal in (False, True):
            frames = []

            def keep(f, r, frames=frames):
                m = r.stats.get("manifold", {})
                frames.append({"rmse": rmse(r.image, refs[f]), "trimmed": trimmed_rmse(r.image, refs[f]), "spp": r.stats["spp"],
                               "paths": m.get("solutions"), "walks": m.get("walks")})

            render_sequence(sc, args.frames, method="reuse", temporal=temporal, time=args.time, progress=False, on_frame=keep)
            per[temporal] = frames
        rows = []
        for f in range(args.frames):
            s_, t_ = per[False][f], per[True][f]
            rows.append({"frame": f, "rmse spatial": s_["rmse"], "rmse temporal": t_["rmse"], "ratio": t_["rmse"] / s_["rmse"],
                         "trimmed spatial": s_["trimmed"], "trimmed temporal": t_["trimmed"],
                         "spp spatial": s_["spp"], "spp temporal": t_["spp"],
                         "paths spatial": s_["paths"], "paths temporal": t_["paths"]})
        later = np.array([r["ratio"] for r in rows[1:]])
        print(f"\n{name}: {args.frames} frames, {args.time:g} s per frame, {sc.width}x{sc.height}")
        print_table(rows, list(rows[0]))

        def mean(key):
            return np.mean([r[key] for r in rows[1:]])

        print(f"frames after the first: mean RMSE spatial {mean('rmse spatial'):.5g}, temporal {mean('rmse temporal'):.5g} "
              f"(trimmed {mean('trimmed spatial'):.5g}, {mean('trimmed temporal'):.5g}); temporal lower on {int((later < 1).sum())} of {len(later)}")
        out[name] = rows
    if args.json:
        write_json(args.json, out)


if __name__ == "__main__":
    main()
