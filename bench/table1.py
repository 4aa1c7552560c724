"""The paper's Table 1 for this implementation: mean Newton iterations per walk of biased SMS
(first and second stage of the two-stage walk) and of `reuse` (its walks start at recorded
vertices and use only the second stage), beside the paper's numbers, and walk success rates.
`reuse` counts the walks started from records (the paper's reuse walks), walks stopped as
duplicates included; `reuse completed` leaves out the walks stopped at their first iterations
because Newton predicted a solution the request already held (most of the starts of a range are
one solution seen from neighbouring pixels), so it is the cost of a walk that runs; `stalled` is
the share of the walks stopped because their residual stopped falling. Progressive
reuse's fresh trials are biased SMS trials, not reuse walks: `explore` is their mean and `reuse
all` the mean over every phase-2 walk; `fixed records` is reuse without progressive records.

    python bench/table1.py [--spp 4] [--scale 0.5]
"""

from __future__ import annotations

import argparse

from common import BENCH_SIZE, PAPER_TABLE1, print_table

from causticl.rendering.engine import render
from causticl.scene import load_scene


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--spp", type=int, default=4)
    ap.add_argument("--scale", type=float, default=0.5, help="fraction of the bench resolution")
    ap.add_argument("--scenes", default=",".join(PAPER_TABLE1))
    args = ap.parse_args()
    rows = []
    for name in args.scenes.split(","):
        w, h = BENCH_SIZE[name]
        sc = load_scene(name, width=int(w * args.scale), height=int(h * args.scale))
        sms = render(sc, method="sms", spp=args.spp, progress=False).stats["manifold"]
        reuse_r = render(sc, method="reuse", spp=args.spp, progress=False).stats
        ru = reuse_r["manifold"]
        sc.reuse.progressive = False
        fixed = render(sc, method="reuse", spp=args.spp, progress=False).stats["manifold"]
        sc.reuse.progressive = True
        sc.reuse.max_iterations = None  # the same budget as SMS, for comparison
        ru20 = render(sc, method="reuse", spp=args.spp, progress=False).stats["manifold"]
        paper = PAPER_TABLE1[name]
        rows.append(
            {
                "scene": name,
                "sms stage1": sms["newton_iterations_mean_stage1"] or None,
                "sms stage2": sms["newton_iterations_mean_stage2"],
                "reuse": ru["newton_iterations_mean_recorded"],
                "reuse completed": ru["newton_iterations_mean_completed"],
                "explore": ru["newton_iterations_mean_explore"],
                "reuse all": ru["newton_iterations_mean"],
                "fixed records": fixed["newton_iterations_mean"],
                "stopped as duplicate": ru["stopped_as_duplicate"] / max(ru["walks"], 1),
                "stalled": ru["stalled"] / max(ru["walks"], 1),
                "reuse (budget 20)": ru20["newton_iterations_mean"],
                "paper sms1": paper[0],
                "paper sms2": paper[1],
                "paper reuse": paper[2],
                "sms success": sms["successes"] / max(sms["walks"], 1),
                "reuse success": ru["successes"] / max(ru["walks"], 1),
                "reuse trials/request": reuse_r["reuse"]["trials_mean"],
            }
        )
    print(f"Mean Newton iterations per walk (failed walks included), {args.spp} spp, {args.scale} x bench resolution")
    print_table(rows, list(rows[0]))


if __name__ == "__main__":
    main()
