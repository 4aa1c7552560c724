"""float32 against float64 manifold walks on the paper scenes: the same walks (same shading
points, light points and seeds) in both precisions.

    python bench/precision.py [--walks N] [--scenes ring,plane,...] [--seed S] [--json FILE]

Per scene: shading points where camera rays (uniform over the film) hit a receiver, light points
uniform on the scene's caustic emitters, seeds uniform on the caster (the SMS seed), the scene's
own solver settings (threshold, iteration budget, constraint, two-stage walk). Printed per scene
and precision: success rate, mean Newton iterations of the successful walks; then the distance
between the float32 solution and the float64 solution of the same seed, relative to the caster's
size (its bounding-box diagonal), over the seeds where both converge to the same solution (the
fraction that do is printed too): median, 99th percentile and maximum. The float64 solutions for
the distance come from a walk with a tighter threshold (1e-10; 1e-6 on normal-mapped casters,
whose map the float64 walk still reads in float32), so the distance is the float32 walk's own
error; next to it the float32 walk against the float64 walk at the same threshold, and the float64
walk at that threshold against the tight one (the threshold's own share). The last columns give
the float32 success rate at thresholds 1e-6 and 1e-7, and the distance of the 1e-7 solutions from
the tight float64 ones: how far below the default float32 goes; and the time per walk of each
precision (after a warm-up batch that compiles the kernels).
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from causticl import manifold
from causticl.scene import load_scene
from causticl.upload import scenegpu

SCENES = ["ring", "ring-normalmapped", "plane", "sphere", "slab"]
# Tightest threshold of the float64 reference walks: far below float32's reach on smooth casters;
# normal-mapped ones are read in float32 by both walks (kernels/normalmap.h), which floors the
# float64 residual near 1e-7.
TIGHT_64 = 1e-10
TIGHT_64_NORMALMAP = 1e-6
ITERATIONS_64 = 40
# Two walks from one seed found "the same solution" when their first vertices are this close,
# relative to the caster's size (distinct solutions of these scenes are much further apart).
SAME_SOLUTION_REL = 1e-3


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _rect_corners(to_world):
    m = np.asarray(to_world, float)
    return m[:3, 3], m[:3, 0], m[:3, 1]


def shading_points(scene, rng, n):
    """Receiver points seen by the camera: primary rays uniform over the film against the
    receiver rectangles (every paper scene receives on a rectangle floor), nearest hit."""
    cam = scenegpu._camera_array(scene)[0]
    fwd, right, up, org = (np.asarray(cam[k][:3], float) for k in ("forward", "right", "up", "origin"))
    out = []
    receivers = [s for s in scene.shapes if s.receiver and s.kind == "rectangle"]
    while len(out) < n:
        f = rng.random((4 * n, 2))
        d = _unit(fwd + right * (2 * f[:, :1] - 1) + up * (1 - 2 * f[:, 1:]))
        best_t = np.full(len(d), np.inf)
        best_p = np.zeros((len(d), 3))
        for s in receivers:
            c, ax, ay = _rect_corners(s.to_world)
            nrm = _unit(np.cross(ax, ay))
            with np.errstate(divide="ignore", invalid="ignore"):
                t = ((c - org) @ nrm) / (d @ nrm)
            p = org + d * t[:, None]
            q = p - c
            inside = (np.abs(q @ ax) <= ax @ ax) & (np.abs(q @ ay) <= ay @ ay) & (t > 0) & (t < best_t)
            best_t[inside], best_p[inside] = t[inside], p[inside]
        out.extend(best_p[np.isfinite(best_t)])
    return np.array(out[:n])


def light_points(scene, rng, n):
    """Uniform points on the caustic emitters (area rectangles; point lights as they are)."""
    pts = []
    for e in scene.emitters:
        if not e.caustic:
            continue
        if e.kind == "point":
            pts.append(np.tile(e.position, (n, 1)))
        elif e.kind == "area" and scene.shapes[e.shape].kind == "rectangle":
            c, ax, ay = _rect_corners(scene.shapes[e.shape].to_world)
            u = rng.random((n, 2)) * 2 - 1
            pts.append(c + u[:, :1] * ax + u[:, 1:] * ay)
    pts = np.concatenate(pts)
    return pts[rng.choice(len(pts), n, replace=False)] if len(pts) > n else pts


def caster_size(scene, caster):
    s = scene.shapes[caster]
    lo, hi = scenegpu.analytic_bbox(s) if s.kind != "mesh" else (s.vertices.min(0), s.vertices.max(0))
    return float(np.linalg.norm(np.asarray(hi) - np.asarray(lo)))


def run_scene(name, walks, seed):
    scene = load_scene(name)
    rng = np.random.default_rng(seed)
    caster = next(i for i, s in enumerate(scene.shapes) if s.caster)
    x0 = shading_points(scene, rng, walks)
    xl = light_points(scene, rng, walks)
    seeds = rng.random((walks, 2))
    p = scene.sms
    has_map = scene.materials[scene.shapes[caster].material].normalmap is not None
    twostage = bool(p.twostage if p.twostage is not None else has_map)
    kw = dict(caster=caster, constraint=p.constraint, twostage=twostage, max_iterations=p.max_iterations)
    timed = {}
    for fp64 in (False, True):
        manifold.solve(scene, x0[:64], xl[:64], seeds[:64], threshold=p.solver_threshold, walk_fp64=fp64, **kw)  # compiles
        t0 = time.perf_counter()
        timed[fp64] = manifold.solve(scene, x0, xl, seeds, threshold=p.solver_threshold, walk_fp64=fp64, **kw)
        timed[fp64]["seconds"] = time.perf_counter() - t0
    r32, r64 = timed[False], timed[True]
    tight = TIGHT_64_NORMALMAP if has_map else TIGHT_64
    kw_tight = dict(kw, max_iterations=ITERATIONS_64)
    t64 = manifold.solve(scene, x0, xl, seeds, threshold=tight, walk_fp64=True, **kw_tight)
    size = caster_size(scene, caster)

    def distances(a, b):
        """Relative distances of the solutions a and b of the seeds where both converge to the
        same solution, and the fraction that do."""
        both = a["converged"] & b["converged"]
        k = min(a["vertices"].shape[1], b["vertices"].shape[1])
        dist = np.linalg.norm(a["vertices"][both, :k] - b["vertices"][both, :k], axis=2)
        dist = np.nanmax(dist, axis=1) / size if dist.size else np.zeros(0)
        same = dist < SAME_SOLUTION_REL
        return dist[same], float(same.mean()) if same.size else float("nan")

    d, same_frac = distances(r32, t64)
    d_same_thr, _ = distances(r32, r64)
    d_thr64, _ = distances(r64, t64)
    deep = {thr: manifold.solve(scene, x0, xl, seeds, threshold=thr, **kw) for thr in (1e-6, 1e-7)}
    deeper = {thr: float(r["converged"].mean()) for thr, r in deep.items()}
    d_deep, _ = distances(deep[1e-7], t64)

    def it(r):
        c = r["converged"]
        return float(r["iterations"][c].mean()) if c.any() else float("nan")

    return {
        "scene": name,
        "walks": walks,
        "threshold": p.solver_threshold,
        "twostage": twostage,
        "us_per_walk_f32": 1e6 * r32["seconds"] / walks,
        "us_per_walk_f64": 1e6 * r64["seconds"] / walks,
        "success_f32": float(r32["converged"].mean()),
        "success_f64": float(r64["converged"].mean()),
        "iterations_f32": it(r32),
        "iterations_f64": it(r64),
        "same_solution": same_frac,
        "dist_median": float(np.median(d)) if d.size else float("nan"),
        "dist_p99": float(np.percentile(d, 99)) if d.size else float("nan"),
        "dist_max": float(d.max()) if d.size else float("nan"),
        # float32 vs float64 at the scene's own threshold, and the float64 walk's own error there
        "dist_same_threshold_median": float(np.median(d_same_thr)) if d_same_thr.size else float("nan"),
        "dist_same_threshold_max": float(d_same_thr.max()) if d_same_thr.size else float("nan"),
        "dist_f64_threshold_median": float(np.median(d_thr64)) if d_thr64.size else float("nan"),
        "dist_f64_threshold_max": float(d_thr64.max()) if d_thr64.size else float("nan"),
        # float32 pushed to 1e-7 against float64 at the tight threshold: float32's own accuracy
        "dist_f32_1e-7_median": float(np.median(d_deep)) if d_deep.size else float("nan"),
        "dist_f32_1e-7_max": float(d_deep.max()) if d_deep.size else float("nan"),
        "tight_64": tight,
        "success_f32_1e-6": deeper[1e-6],
        "success_f32_1e-7": deeper[1e-7],
        "failures_f32": {manifold.CAUSES[c]: int(v) for c, v in enumerate(np.bincount(r32["failure"], minlength=len(manifold.CAUSES))) if v and c},
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--walks", type=int, default=1024)
    ap.add_argument("--scenes", default=",".join(SCENES))
    ap.add_argument("--seed", type=int, default=20261213)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    rows = []
    head = (
        f"{'scene':18s} {'success f32/f64':>16s} {'iters f32/f64':>14s} {'same':>6s} {'f32-f64* med':>12s} {'p99':>9s} {'max':>9s}"
        f" {'f32-f64 med/max':>18s} {'f64-f64* med/max':>18s} {'f32 @1e-6/1e-7':>15s} {'f32@1e-7-f64* med/max':>22s} {'us/walk f32/f64':>16s}"
    )
    print(head)
    print("(f64*: float64 at the tight threshold; distances relative to the caster's size)")
    for name in a.scenes.split(","):
        r = run_scene(name, a.walks, a.seed)
        rows.append(r)
        print(
            f"{name:18s} {r['success_f32']:7.3f}/{r['success_f64']:.3f} {r['iterations_f32']:6.2f}/{r['iterations_f64']:5.2f}"
            f" {r['same_solution']:6.3f} {r['dist_median']:12.2e} {r['dist_p99']:9.2e} {r['dist_max']:9.2e}"
            f" {r['dist_same_threshold_median']:9.2e}/{r['dist_same_threshold_max']:.2e}"
            f" {r['dist_f64_threshold_median']:9.2e}/{r['dist_f64_threshold_max']:.2e}"
            f" {r['success_f32_1e-6']:7.3f}/{r['success_f32_1e-7']:.3f}"
            f" {r['dist_f32_1e-7_median']:12.2e}/{r['dist_f32_1e-7_max']:.2e}"
            f" {r['us_per_walk_f32']:8.1f}/{r['us_per_walk_f64']:.1f}",
            flush=True,
        )
    if a.json:
        with open(a.json, "w") as f:
            json.dump(rows, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
