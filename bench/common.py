"""Shared pieces of the benchmarks: bench resolutions, references, timing helpers."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
REFERENCES = REPO / "references"
# Where benches cache what they make (references, runs); git ignores it.
RESULTS = REPO / "bench" / "results"
# Bootstrap resamples behind the benches' 90 % intervals.
BOOTSTRAP = 2000
# The paper's aspect ratios at a quarter of its size, on a 2-core machine.
BENCH_SIZE = {"ring": (360, 270), "ring-normalmapped": (360, 270), "plane": (480, 270), "sphere": (480, 270), "slab": (480, 270), "plane-rough": (480, 270)}
# The paper's Table 1 (mean Newton iterations per walk): SMS first stage, second stage; ours.
PAPER_TABLE1 = {
    "ring-normalmapped": (16.7, 8.7, 2.5),
    "plane": (10.5, 13.5, 1.9),
    "sphere": (11.2, 6.5, 2.9),
    "slab": (None, 18.4, 4.1),
}


def reference_noise(name: str) -> float:
    """The reference's own RMSE noise (estimated by make_references.py from its parts)."""
    meta = REFERENCES / f"{name}.json"
    return float(json.loads(meta.read_text()).get("noise_rmse", 0.0)) if meta.exists() else 0.0


def rmse_without_reference_noise(rmse: float, noise: float) -> float:
    """E[RMSE^2] against a noisy reference is the true MSE plus the reference's variance."""
    return float(np.sqrt(max(rmse * rmse - noise * noise, 0.0)))


def reference(name: str, size: tuple[int, int], layer: str | None = None) -> np.ndarray:
    """The reference EXR of a scene at `size`, made by bench/make_references.py (its RGB, or its
    `caustics` layer)."""
    from causticl.imageio import read_image

    path = REFERENCES / f"{name}.exr"
    if not path.exists():
        sys.exit(f"no reference {path}: run `python bench/make_references.py --scenes {name}` first")
    img = read_image(path, layer)
    if img.shape[:2] != (size[1], size[0]):
        sys.exit(f"reference {path} is {img.shape[1]}x{img.shape[0]}, the bench renders {size[0]}x{size[1]}: remake it")
    return img


def print_table(rows: list[dict], columns: list[str]) -> None:
    widths = {c: max(len(c), *(len(_fmt(r.get(c))) for r in rows)) for c in columns}
    print("  ".join(c.ljust(widths[c]) for c in columns))
    for r in rows:
        print("  ".join(_fmt(r.get(c)).ljust(widths[c]) for c in columns))


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def write_json(path, obj) -> None:
    Path(path).write_text(json.dumps(obj, indent=2, default=float) + "\n")
