"""Mean Newton iterations per walk of two-stage biased SMS, per stage, on the normal-mapped paper
scenes, beside the paper's figures for SMS (its Table 1), and the walk success rate.

    python bench/newton_iterations.py [--spp 4] [--scale 0.5]
"""

from __future__ import annotations

import argparse

from common import BENCH_SIZE, PAPER_TABLE1, print_table

from causticl.rendering.engine import render
from causticl.scene import load_scene

SCENES = ["ring-normalmapped", "plane", "sphere"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--spp", type=int, default=4)
    ap.add_argument("--scale", type=float, default=0.5, help="fraction of the bench resolution")
    args = ap.parse_args()
    rows = []
    for name in SCENES:
        w, h = BENCH_SIZE[name]
        sc = load_scene(name, width=int(w * args.scale), height=int(h * args.scale))
        sc.sms.twostage = True
        m = render(sc, method="sms", spp=args.spp, progress=False).stats["manifold"]
        paper = PAPER_TABLE1[name]
        rows.append(
            {
                "scene": name,
                "stage 1": m["newton_iterations_mean_stage1"],
                "stage 2": m["newton_iterations_mean_stage2"],
                "all walks": m["newton_iterations_mean"],
                "paper stage 1": paper[0],
                "paper stage 2": paper[1],
                "walks": m["walks"],
                "success rate": m["successes"] / max(m["walks"], 1),
                "M": sc.sms.trials,
            }
        )
    print(f"Two-stage biased SMS, {args.spp} spp at {args.scale} x the bench resolution; failed walks included")
    print_table(rows, list(rows[0]))


if __name__ == "__main__":
    main()
