"""Soak: one long sequence (method reuse with temporal reuse) on a small animated scene, watching
host memory and device memory over time; both must stay flat.

    python bench/soak.py                      # an hour
    python bench/soak.py --minutes 3 --log soak.jsonl

The scene is the built-in Ring at a small size with fewer SMS trials, its light turning about
the vertical axis (an animation key added here), so that every frame moves the light, reuses
the previous frame's path records and renders in well under a second on two CPU cores. Every
--every seconds a line shows frames done, host RSS (VmRSS from /proc/self/status) and the
render's device bytes (stats `device_bytes`). At the end: memory at the start (after the warm-up
frames, when the pools have their final size) and at the end, and whether both were flat.
Exit status 1 if they were not.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

# The first frames allocate what the sequence keeps (the program, the record pools, the
# previous-frame buffers of temporal reuse): memory is measured from the frame after these.
WARMUP_FRAMES = 3
# Host RSS may wander by allocator noise; growth beyond this from the start of the measured
# span to its end is a leak (a frame's buffers and images are well under a MiB here).
RSS_TOLERANCE_BYTES = 16 << 20
DEGREES_PER_FRAME = 0.5


def rss_bytes() -> int:
    """Resident set size of this process, from /proc/self/status (no psutil)."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    raise RuntimeError("no VmRSS in /proc/self/status")


def soak_scene(args):
    from causticl.scene import load_scene, model

    scene = load_scene(args.scene, width=args.width, height=args.height, **{"sms.trials": args.trials, "reuse.trials": args.trials})
    if not scene.animation:
        scene.animation.append(
            model.AnimationKey(target="emitter:0", kind="rotate", axis=np.array([0.0, 1.0, 0.0]), center=np.zeros(3), degrees_per_frame=DEGREES_PER_FRAME)
        )
    return scene


class SoakDone(Exception):
    pass


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=60.0)
    ap.add_argument("--scene", default="ring")
    ap.add_argument("--width", type=int, default=48)
    ap.add_argument("--height", type=int, default=36)
    ap.add_argument("--spp", type=int, default=4, help="samples per pixel per frame")
    ap.add_argument("--trials", type=int, default=4, help="sms.trials and reuse.trials")
    ap.add_argument("--device")
    ap.add_argument("--every", type=float, default=15.0, help="seconds between progress lines")
    ap.add_argument("--log", help="write one JSON line per frame here")
    args = ap.parse_args(argv)

    from causticl.rendering.sequence import render_sequence

    scene = soak_scene(args)
    log = open(args.log, "w") if args.log else None
    t0 = time.monotonic()
    deadline = t0 + 60.0 * args.minutes
    # Only summaries are kept (the per-frame rows go to --log): a list of rows would itself grow
    # the RSS this measures.
    acc = {"frames": 0, "start": None, "last": None, "max_rss": 0, "device": set(), "nonfinite": 0, "render_s": 0.0}
    next_line = [t0]

    def on_frame(frame, result):
        s = result.stats
        row = {"frame": frame, "t_s": time.monotonic() - t0, "rss_bytes": rss_bytes(), "device_bytes": int(s["device_bytes"]),
               "frame_s": s["time_s"], "stored_paths": s.get("reuse", {}).get("stored_paths"), "nonfinite": s["nonfinite_samples"]}
        acc["frames"] += 1
        acc["nonfinite"] += row["nonfinite"]
        if acc["frames"] > WARMUP_FRAMES:
            if acc["start"] is None:
                acc["start"] = row
            acc["last"] = row
            acc["max_rss"] = max(acc["max_rss"], row["rss_bytes"])
            acc["device"].add(row["device_bytes"])
            acc["render_s"] += row["frame_s"]
        if log is not None:
            log.write(json.dumps(row) + "\n")
            log.flush()
        now = time.monotonic()
        if now >= next_line[0] or frame == WARMUP_FRAMES:
            print(f"{row['t_s']:8.1f} s  frame {frame:6d}  rss {row['rss_bytes'] / 2**20:8.1f} MiB  device {row['device_bytes']:>10d} B  "
                  f"{row['frame_s']:.2f} s/frame  {row['stored_paths']} records", flush=True)
            next_line[0] = now + args.every
        if now >= deadline:
            raise SoakDone

    try:
        render_sequence(scene, 10**9, method="reuse", temporal=True, spp=args.spp, device=args.device, seed=0, progress=False,
                        on_frame=on_frame, keep_stats=False)
    except SoakDone:
        pass
    finally:
        if log is not None:
            log.close()

    start, end = acc["start"], acc["last"]
    if start is None or end is start:
        print(f"only {acc['frames']} frames: run longer", file=sys.stderr)
        return 1
    measured = acc["frames"] - WARMUP_FRAMES
    rss_flat = end["rss_bytes"] - start["rss_bytes"] <= RSS_TOLERANCE_BYTES
    device_flat = len(acc["device"]) == 1
    print(f"frames completed: {acc['frames']} in {end['t_s']:.0f} s ({acc['render_s'] / measured:.2f} s/frame render time)")
    print(f"host RSS: start {start['rss_bytes'] / 2**20:.1f} MiB (frame {start['frame']}), end {end['rss_bytes'] / 2**20:.1f} MiB "
          f"(frame {end['frame']}), max {acc['max_rss'] / 2**20:.1f} MiB: {'flat' if rss_flat else 'GROWING'}")
    print(f"device bytes: start {start['device_bytes']}, end {end['device_bytes']}, distinct values {sorted(acc['device'])}: "
          f"{'flat' if device_flat else 'GROWING'}")
    print(f"non-finite samples: {acc['nonfinite']}")
    return 0 if rss_flat and device_flat and acc["nonfinite"] == 0 else 1

if __name__ == "__main__":
    sys.exit(main())
