"""What per-scene kernel specialisation buys (docs/architecture.md, feature switches), and what builds cost.

    python bench/specialization.py [--cases box:pt,ring:sms] [--width 160] [--height 120]
                                   [--seconds 2] [--rounds 5] [--scenes all] [--methods all]
                                   [--no-builds] [--json FILE]

Speed: each case (scene:method) renders with its own program and with an everything-enabled one
(every content switch HAS_* on, the method's switches and MAX_CHAIN unchanged), forced through
engine.open_session(extra_defines=...), which exists for this bench only. SMS cases add a third
program that also lifts MAX_CHAIN to the limit (a walk not sized for the scene; it also lets SMS
cover longer chains, so its image is not the same). The programs are built and their kernels
launched once before timing; then timed renders of --seconds each alternate between them for
--rounds rounds, and the best samples/s of each counts (the machine is shared: the best is the
least disturbed). The own and everything-enabled programs must give the same image at equal
samples, which is checked.

Builds: every distinct program of the built-in scenes x methods, built and launched once (one
1-spp render at 8x8 pixels, as `causticl warm` does) in a subprocess on fresh CAUSTICL_CACHE_DIR
and POCL_CACHE_DIR folders in a temp dir (cold), then again in a second subprocess on the same
folders (cached). "launch" is the first render's time beyond the build: scene upload and, cold,
PoCL's native code generation of each kernel (the first cold program also pays for the BVH
builder's program).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from common import print_table, write_json

from causticl.upload.features import SCENE_SWITCHES

HERE = Path(__file__).resolve()
# Every content switch kernels/ knows (features.derive_features sets a subset per scene).
EVERYTHING = SCENE_SWITCHES
# Acceptance (issue "leave out what a scene does not need"): a cached build under half a second;
# goal: the largest program's cold build under 10 s on 2 cores.
CACHED_BUILD_LIMIT_S = 0.5
COLD_BUILD_GOAL_S = 10.0


# ---- speed ------------------------------------------------------------------------------------

def speed_case(name: str, method: str, width: int, height: int, seconds: float, rounds: int) -> list[dict]:
    import numpy as np

    from causticl.rendering import engine
    from causticl.scene import load_scene
    from causticl.scene.chains import MAX_CHAIN_LIMIT

    scene = load_scene(name, width=width, height=height)
    variants = {"own": None, "everything": dict.fromkeys(EVERYTHING, 1)}
    sessions = {}
    for label, extra in variants.items():
        sessions[label] = engine.open_session(scene, method, "cpu", extra_defines=extra, log=lambda m: None)
    if sessions["own"].features.has("SMS"):
        extra = {**dict.fromkeys(EVERYTHING, 1), "MAX_CHAIN": MAX_CHAIN_LIMIT}
        sessions[f"everything, MAX_CHAIN={MAX_CHAIN_LIMIT}"] = engine.open_session(scene, method, "cpu", extra_defines=extra, log=lambda m: None)
    images = {label: engine.run_passes(s, spp=2, seed=1).image for label, s in sessions.items()}  # also launches every kernel
    best = dict.fromkeys(sessions, 0.0)
    for _ in range(rounds):
        for label, s in sessions.items():
            r = engine.run_passes(s, time=seconds, seed=0)
            best[label] = max(best[label], r.stats["samples_per_second"])
    rows = []
    for label, s in sessions.items():
        rows.append({
            "case": f"{name}:{method}",
            "program": label,
            "switches": len(s.features.names),
            "source_kB": round(len(s.built.source) / 1024, 1),
            "samples/s": round(best[label]),
            "own/this": round(best["own"] / best[label], 3) if best[label] > 0 else None,
            "same_image": bool(np.array_equal(images[label], images["own"])),
        })
    return rows


# ---- builds (the worker runs in a subprocess on the cache folders it is given) ----------------

def build_worker(scene_names: list[str], methods: list[str]) -> None:
    from causticl.commands import warm
    from causticl.opencl.context import context_and_queue
    from causticl.opencl.device import select_devices
    from causticl.rendering import engine
    from causticl.scene import load_scene

    dev = select_devices("cpu")[0]
    ctx, _ = context_and_queue(dev)
    seen: dict[str, str] = {}
    for name in scene_names:
        scene = load_scene(name, width=warm.WARM_SIDE, height=warm.WARM_SIDE)
        for method in methods:
            features, _, built = engine.build_program(scene, method, dev, ctx)
            row = {"scene": name, "method": method, "key": built.key, "switches": len(features.names), "source_kB": round(len(built.source) / 1024, 1)}
            if built.key in seen:
                row["same_as"] = seen[built.key]
            else:
                seen[built.key] = f"{name} {method}"
                row.update(build_s=built.build_s, cache_hit=built.cache_hit, launch_s=warm.prime(scene, method, dev))
            print(json.dumps(row), flush=True)


def run_worker(cache_dir: Path, scene_names: list[str], methods: list[str]) -> list[dict]:
    env = {k: v for k, v in os.environ.items() if k != "POCL_CACHE_DIR"}
    env["CAUSTICL_CACHE_DIR"] = str(cache_dir)  # causticl points POCL_CACHE_DIR inside it
    cmd = [sys.executable, str(HERE), "--worker", "--scenes", ",".join(scene_names), "--methods", ",".join(methods)]
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    if out.returncode != 0:
        sys.exit(f"build worker failed:\n{out.stderr}")
    return [json.loads(line) for line in out.stdout.splitlines() if line.startswith("{")]


# Cached passes to try: kernels/ edited while the bench runs (a shared checkout) makes a cached
# pass rebuild what changed; the next pass then finds it cached.
CACHED_PASSES = 3


def builds(scene_names: list[str], methods: list[str]) -> list[dict]:
    """Cold figures from the first pass; cached ones from the first later pass that hit."""
    with tempfile.TemporaryDirectory(prefix="causticl-spec-") as tmp:
        t0 = time.perf_counter()
        cold = run_worker(Path(tmp), scene_names, methods)
        walls = [time.perf_counter() - t0]
        cached: dict = {}
        want = {(c["scene"], c["method"]) for c in cold if "same_as" not in c}
        for _ in range(CACHED_PASSES):
            t0 = time.perf_counter()
            for w in run_worker(Path(tmp), scene_names, methods):
                if w.get("cache_hit") and (w["scene"], w["method"]) not in cached:
                    cached[(w["scene"], w["method"])] = w
            walls.append(time.perf_counter() - t0)
            if want <= set(cached):
                break
    print(f"\nbuild passes (wall, subprocess start included): cold {walls[0]:.0f} s, cached " + ", ".join(f"{t:.0f} s" for t in walls[1:]))
    rows = []
    for c in cold:
        key = (c["scene"], c["method"])
        row = {"scene": c["scene"], "method": c["method"], "switches": c["switches"], "source_kB": c["source_kB"]}
        if "same_as" in c:
            row["cold_build_s"] = f"= {c['same_as']}"
            rows.append(row)
            continue
        # A cold pass can only find a program cached when kernels/ changed back meanwhile.
        if c["cache_hit"]:
            row["cold_build_s"] = "source changed"
        else:
            row.update(cold_build_s=round(c["build_s"], 2), cold_launch_s=round(c["launch_s"], 2))
        w = cached.get(key)
        if w is None:
            row["cached_build_s"] = "source changed"
        else:
            row.update(cached_build_s=round(w["build_s"], 3), cached_launch_s=round(w["launch_s"], 3))
        rows.append(row)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cases", default="box:pt,ring:sms", help="scene:method pairs for the speed comparison ('' for none)")
    ap.add_argument("--width", type=int, default=160)
    ap.add_argument("--height", type=int, default=120)
    ap.add_argument("--seconds", type=float, default=2.0, help="length of each timed render")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--scenes", default="all", help="scenes for the build table (comma list or all)")
    ap.add_argument("--methods", default="all", help="methods for the build table (comma list or all)")
    ap.add_argument("--no-builds", action="store_true")
    ap.add_argument("--json", help="write every figure here")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()

    from causticl.scene import scenes
    from causticl.scene.checks import METHODS

    scene_names = scenes() if args.scenes == "all" else args.scenes.split(",")
    methods = list(METHODS) if args.methods == "all" else args.methods.split(",")
    if args.worker:
        build_worker(scene_names, methods)
        return

    from causticl.opencl.device import select_devices

    print(f"device: {select_devices('cpu')[0].name}, {os.cpu_count()} cores")
    report: dict = {}
    if args.cases:
        speed = []
        for case in args.cases.split(","):
            name, method = case.split(":")
            speed += speed_case(name, method, args.width, args.height, args.seconds, args.rounds)
        print(f"\nspeed at {args.width}x{args.height}, best of {args.rounds} renders of {args.seconds:g} s each:")
        print_table(speed, ["case", "program", "switches", "source_kB", "samples/s", "own/this", "same_image"])
        report["speed"] = speed
    if not args.no_builds:
        rows = builds(scene_names, methods)
        print("\nbuilds (one program per line; '= S M': the same program as scene S, method M):")
        print_table(rows, ["scene", "method", "switches", "source_kB", "cold_build_s", "cold_launch_s", "cached_build_s", "cached_launch_s"])
        worst_cold = max((r for r in rows if isinstance(r.get("cold_build_s"), float)), key=lambda r: r["cold_build_s"])
        worst_cached = max((r for r in rows if isinstance(r.get("cached_build_s"), float)), key=lambda r: r["cached_build_s"])
        print(
            f"\nlargest cold build: {worst_cold['scene']} {worst_cold['method']} {worst_cold['cold_build_s']:.2f} s "
            f"(goal < {COLD_BUILD_GOAL_S:g} s: {'met' if worst_cold['cold_build_s'] < COLD_BUILD_GOAL_S else 'NOT met'}); "
            f"slowest cached build {worst_cached['cached_build_s']:.3f} s "
            f"(acceptance < {CACHED_BUILD_LIMIT_S:g} s: {'met' if worst_cached['cached_build_s'] < CACHED_BUILD_LIMIT_S else 'NOT met'})"
        )
        report["builds"] = rows
    if args.json:
        write_json(args.json, report)


if __name__ == "__main__":
    main()
