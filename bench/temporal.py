"""Temporal reuse on the dynamic scenes (the paper's Figures 11 and 12): `moving-light` and
`deforming`, equal time per frame with and without temporal reuse, RMSE per frame against
per-frame references (sms-unbiased renders of each frame, made here and cached in references/).

    python bench/temporal.py [--frames 6] [--time 15] [--ref-time 100] [--scale 0.25]

At these defaults (120x67) a reference frame gets 6.7 times a frame's time; at 240x135 with 60 s
references (4 times), the per-frame errors were close to the references' own noise.
"""

from __future__ import annotations

import argparse
import copy

import numpy as np
from common import BENCH_SIZE, REFERENCES, print_table, write_json

from causticl.commands.compare import trimmed_rmse
from causticl.imageio import read_image, write_image
from causticl.rendering.engine import render
from causticl.rendering.film import rmse
from causticl.rendering.sequence import render_sequence, scene_at
from causticl.scene import load_scene


def frame_reference(name, scene, frame, seconds):
    path = REFERENCES / f"{name}_{scene.width}x{scene.height}_frame{frame:03d}.exr"
    if path.exists():
        return read_image(path)
    from causticl.rendering.sequence import frame_seed

    r = render(scene_at(scene, frame), method="sms-unbiased", time=seconds, seed=frame_seed(977, frame), progress=False)
    REFERENCES.mkdir(exist_ok=True)
    write_image(path, r.image, metadata={"method": "sms-unbiased", "spp": r.stats["spp"], "time_s": r.stats["time_s"]})
    return r.image


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frames", type=int, default=6)
    ap.add_argument("--time", type=float, default=15.0, help="seconds per frame")
    ap.add_argument("--ref-time", type=float, default=100.0, help="seconds per reference frame")
    ap.add_argument("--scale", type=float, default=0.25, help="fraction of the bench resolution")
    ap.add_argument("--scenes", default="moving-light,deforming")
    ap.add_argument("--json")
    args = ap.parse_args()
    out = {}
    for name in args.scenes.split(","):
        w, h = BENCH_SIZE["plane"]
        sc = load_scene(name, width=int(w * args.scale), height=int(h * args.scale))
        refs = [frame_reference(name, sc, f, args.ref_time) for f in range(args.frames)]
        # Without temporal reuse, with it, and, where temporal frames run phase 1 at a lower rate,
        # without it at that rate too: whether the previous frame's records, or only the
        # cheaper phase 1, make the difference.
        configs = [("spatial", False, {}), ("temporal", True, {})]
        if sc.reuse.temporal_phase1_spp < sc.reuse.phase1_spp:
            configs.append((f"spatial p1={sc.reuse.temporal_phase1_spp}", False, {"phase1_spp": sc.reuse.temporal_phase1_spp}))
        per = {}
        for label, temporal, overrides in configs:
            frames = []

            def keep(f, r, frames=frames):
                m = r.stats.get("manifold", {})
                frames.append({"rmse": rmse(r.image, refs[f]), "trimmed": trimmed_rmse(r.image, refs[f]), "spp": r.stats["spp"], "paths": m.get("solutions")})

            csc = copy.deepcopy(sc)
            for k, v in overrides.items():
                setattr(csc.reuse, k, v)
            render_sequence(csc, args.frames, method="reuse", temporal=temporal, time=args.time, progress=False, on_frame=keep)
            per[label] = frames
        rows = []
        for f in range(args.frames):
            row = {"frame": f}
            for key in ("rmse", "trimmed", "spp", "paths"):
                for label in per:
                    row[f"{key} {label}"] = per[label][f][key]
            row["ratio"] = row["rmse temporal"] / row["rmse spatial"]
            rows.append(row)
        later = np.array([r["ratio"] for r in rows[1:]])
        print(f"\n{name}: {args.frames} frames, {args.time:g} s per frame, {sc.width}x{sc.height}")
        print_table(rows, list(rows[0]))

        def mean(key):
            return np.mean([r[key] for r in rows[1:]])

        means = ", ".join(f"{label} {mean('rmse ' + label):.5g} (trimmed {mean('trimmed ' + label):.5g})" for label in per)
        print(f"frames after the first, mean RMSE: {means}; temporal lower than spatial on {int((later < 1).sum())} of {len(later)}")
        out[name] = rows
    if args.json:
        write_json(args.json, out)


if __name__ == "__main__":
    main()
