"""Light-sampling variance against Mitsuba 3 on a small sphere emitter over a rough mirror.

tests/data/sphere-light-mirror.xml (sphere emitter of radius 0.4 about 8 units away, a GGX
aluminium mirror with alpha 0.08, a diffuse floor) rendered by causticl's path tracer and by
Mitsuba 3 `scalar_rgb` at the same spp, each against one long Mitsuba reference: the image means
and the RMSEs, and their ratio (causticl / Mitsuba; the goal is at most 1.1).

    python bench/sphere_light_variance.py [--spp 256] [--ref-spp 8192] [--runs 2]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
SCENE = REPO / "tests" / "data" / "sphere-light-mirror.xml"
sys.path.insert(0, str(REPO / "tests" / "support"))


def measure(spp: int = 256, ref_spp: int = 8192, runs: int = 2, width: int = 64, height: int = 48) -> dict:
    from mitsuba_oracle import render_mitsuba

    from causticl.rendering.engine import render
    from causticl.scene import load_scene

    ref = render_mitsuba(SCENE, ref_spp, 1000, width=width, height=height)
    scene = load_scene(SCENE, width=width, height=height)
    ours, theirs = [], []
    for run in range(runs):
        ours.append(np.asarray(render(scene, method="pt", spp=spp, seed=run + 1, progress=False).image, np.float64)[..., :3])
        theirs.append(render_mitsuba(SCENE, spp, run + 1, width=width, height=height))
    rmse = lambda x: float(np.sqrt(np.mean((x - ref) ** 2)))  # noqa: E731
    r_ours = float(np.mean([rmse(x) for x in ours]))
    r_theirs = float(np.mean([rmse(x) for x in theirs]))
    return {
        "spp": spp,
        "ref_spp": ref_spp,
        "mean_ref": float(ref.mean()),
        "mean_causticl": float(np.mean([x.mean() for x in ours])),
        "mean_mitsuba": float(np.mean([x.mean() for x in theirs])),
        "mean_causticl_runs": [float(x.mean()) for x in ours],
        "mean_mitsuba_runs": [float(x.mean()) for x in theirs],
        "rmse_causticl": r_ours,
        "rmse_mitsuba": r_theirs,
        "rmse_ratio": r_ours / r_theirs,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spp", type=int, default=256)
    ap.add_argument("--ref-spp", type=int, default=8192)
    ap.add_argument("--runs", type=int, default=2)
    a = ap.parse_args(argv)
    m = measure(a.spp, a.ref_spp, a.runs)
    print(f"reference mean {m['mean_ref']:.5f} ({m['ref_spp']} spp, Mitsuba 3 scalar_rgb)")
    print(f"causticl pt  {m['spp']} spp: mean {m['mean_causticl']:.5f}  RMSE {m['rmse_causticl']:.5f}")
    print(f"mitsuba path {m['spp']} spp: mean {m['mean_mitsuba']:.5f}  RMSE {m['rmse_mitsuba']:.5f}")
    print(f"RMSE ratio causticl / mitsuba: {m['rmse_ratio']:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
