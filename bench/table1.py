"""The paper's Table 1 for this implementation: mean Newton iterations per walk of biased SMS
(first and second stage of the two-stage walk) and of `reuse` (its walks start at recorded
vertices and use only the second stage), beside the paper's numbers, and walk success rates.

Where it is measured. The figures depend on the resolution: a record seeds the walks of pixels a
pixel or two away, so the larger a pixel's footprint, the farther a seed lies from the root it
leads to and the more often that root does not exist at the neighbour (a fold of the caustic
lies between them). The default is the paper's setting: each scene's own film (1920x1080 for
plane, sphere and slab, 720x540 for ring-normalmapped), of which the authors' render scripts
take a 1080x1080 crop at (420, 0) on the 16:9 films (results/*/render_*_reuse_spatial.py in
xuxiaofeng1024/specular-manifold-sampling-spatiotemporal-reuse, for sphere and slab; plane's
film is the same and gets the same crop), 4 spp. `--scale S` renders the
whole image at S x the bench resolution instead: faster, and coarser, so every reuse figure is
higher there.

What is counted. Every walk that reached Newton (a seed ray that misses its caster is no walk),
failed walks included, each with the steps it took; a step halved because the proposal left the
caster counts as one, as in the authors' solver. The SMS columns are reuse's phase 1, biased SMS
with M = reuse.trials at reuse.phase1_spp, as the paper's are its pilot run's. `reuse` counts the
walks started from records (the paper's reuse walks), walks stopped as duplicates included: such
a walk stops once Newton predicts a solution the request already holds, where the authors' code
walks it to convergence and then drops it, so those walks cost fewer steps here. `reuse
completed` leaves them out: the cost of a walk that runs. `stalled` is the share of the walks
stopped because their residual stopped falling. Progressive reuse's fresh trials are biased SMS
trials, not reuse walks: `explore` is their mean and `reuse all` the mean over every phase-2
walk. With --variants, `fixed records` is reuse without progressive records and `reuse (budget
20)` reuse with SMS's iteration budget (two more renders per scene).

    python bench/table1.py [--spp 4] [--scale S] [--scenes ...] [--variants]
"""

from __future__ import annotations

import argparse
import time

from common import BENCH_SIZE, PAPER_TABLE1, print_table

from causticl.rendering.engine import render
from causticl.scene import load_scene

# The authors' crop of the 16:9 films (their render scripts: crop_s 1080, crop_x 420, crop_y 0).
PAPER_CROP = ((420, 0), (1080, 1080))


def paper_scene(name: str):
    """The scene at the paper's resolution: its own film, cropped as the authors' scripts crop it."""
    sc = load_scene(name)
    (ox, oy), (cw, ch) = PAPER_CROP
    if sc.camera.width >= ox + cw and sc.camera.height >= oy + ch:
        sc.camera.crop_offset, sc.camera.crop_size = (ox, oy), (cw, ch)
    return sc


def share(m: dict, key: str) -> float:
    """The share of the walks that `key` counts."""
    return m[key] / max(m["walks"], 1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--spp", type=int, default=4)
    ap.add_argument("--scale", type=float, default=None, help="render the whole image at this fraction of the bench resolution")
    ap.add_argument("--scenes", default=",".join(PAPER_TABLE1))
    ap.add_argument("--variants", action="store_true", help="also reuse without progressive records and with a budget of 20")
    args = ap.parse_args()
    rows = []
    for name in args.scenes.split(","):
        if args.scale is None:
            sc = paper_scene(name)
        else:
            w, h = BENCH_SIZE[name]
            sc = load_scene(name, width=int(w * args.scale), height=int(h * args.scale))
        t0 = time.perf_counter()
        r = render(sc, method="reuse", spp=args.spp, progress=False).stats
        seconds = time.perf_counter() - t0
        ru, p1 = r["manifold"], r["reuse"]["phase1"]
        paper = PAPER_TABLE1[name]
        row = {
            "scene": name,
            "pixels": f"{sc.width}x{sc.height}" + (f" of {sc.camera.width}x{sc.camera.height}" if sc.camera.crop_size else ""),
            "sms stage1": p1["newton_iterations_mean_stage1"] or None,
            "sms stage2": p1["newton_iterations_mean_stage2"],
            "reuse": ru["newton_iterations_mean_recorded"],
            "reuse completed": ru["newton_iterations_mean_completed"],
            "stopped as duplicate": share(ru, "stopped_as_duplicate"),
            "stalled": share(ru, "stalled"),
            "explore": ru["newton_iterations_mean_explore"],
            "reuse all": ru["newton_iterations_mean"],
            "paper sms1": paper[0],
            "paper sms2": paper[1],
            "paper reuse": paper[2],
            "sms success": share(p1, "successes"),
            "reuse success": share(ru, "successes"),
            "reuse trials/request": r["reuse"]["trials_mean"],
            "time (s)": seconds,
        }
        if args.variants:
            sc.reuse.progressive = False
            row["fixed records"] = render(sc, method="reuse", spp=args.spp, progress=False).stats["manifold"]["newton_iterations_mean_recorded"]
            sc.reuse.progressive = True
            sc.reuse.max_iterations = None  # the same budget as SMS, for comparison
            row["reuse (budget 20)"] = render(sc, method="reuse", spp=args.spp, progress=False).stats["manifold"]["newton_iterations_mean_recorded"]
        rows.append(row)
        print(f"{name}: reuse {row['reuse']:.3g} (paper {paper[2]}), {seconds:.0f} s", flush=True)
    where = "the paper's resolution" if args.scale is None else f"{args.scale} x bench resolution"
    print(f"Mean Newton iterations per walk (failed walks included), {args.spp} spp, {where}")
    print_table(rows, list(rows[0]))


if __name__ == "__main__":
    main()
