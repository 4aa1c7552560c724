"""Fixed-seed fingerprints of every built-in scene and method at a tiny size.

A refactoring that claims to preserve behaviour records the fingerprints before the change and
compares after it: the images (and caustics layers) must be bitwise identical.

    python bench/fingerprint.py --out before.json
    ... change the code ...
    python bench/fingerprint.py --compare before.json

Only the public API is used, so the script runs unchanged across a reorganisation of the package.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys

import numpy as np

import causticl
from causticl.scene.checks import METHODS

# Small enough that the 60 renders take a few minutes on two cores, large enough that the reuse
# ranges (2^n x 2^n tiles) and the SMS chunks see more than one tile.
WIDTH, HEIGHT, SPP, SEED = 24, 18, 2, 7


def digest(a: np.ndarray | None) -> str | None:
    if a is None:
        return None
    return hashlib.sha256(np.ascontiguousarray(a, np.float32).tobytes()).hexdigest()[:16]


def fingerprints(scenes: list[str], methods: list[str]) -> dict:
    out = {}
    for name in scenes:
        for method in methods:
            scene = causticl.load_scene(name, width=WIDTH, height=HEIGHT)
            result = causticl.render(scene, method=method, spp=SPP, seed=SEED, progress=False, caustics_layer=True)
            out[f"{name}/{method}"] = {"image": digest(result.image), "caustics": digest(result.caustic)}
            print(f"{name:18s} {method:13s} {out[f'{name}/{method}']['image']}", flush=True)
    return out


def main() -> int:
    from causticl.scene import scenes as builtin_scenes

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", help="write the fingerprints to this JSON file")
    ap.add_argument("--compare", help="compare against fingerprints written earlier; exit 1 on any difference")
    ap.add_argument("--scenes", help="comma-separated subset of the built-in scenes")
    ap.add_argument("--methods", default=",".join(METHODS))
    args = ap.parse_args()
    names = args.scenes.split(",") if args.scenes else list(builtin_scenes())
    got = fingerprints(names, args.methods.split(","))
    if args.out:
        with open(args.out, "w") as f:
            json.dump(got, f, indent=1, sort_keys=True)
    if args.compare:
        with open(args.compare) as f:
            want = json.load(f)
        bad = [k for k in got if want.get(k) != got[k]]
        for k in bad:
            print(f"DIFFERS {k}: {want.get(k)} -> {got[k]}")
        print(f"{len(got) - len(bad)} of {len(got)} identical")
        return 1 if bad else 0
    return 0


if __name__ == "__main__":
    sys.exit(main())
