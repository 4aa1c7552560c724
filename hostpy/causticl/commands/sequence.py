"""`causticl sequence`: an animated scene rendered frame by frame (causticl.rendering.sequence),
with temporal reuse for method reuse.

    causticl sequence SCENE --frames N -o out_%04d.exr [--stats frames.jsonl] [--temporal | --no-temporal]
"""

from __future__ import annotations

import json
import sys

from causticl.commands.common import EXIT_INTERRUPTED, EXIT_OK, add_allow_outside_paths, check_frame_pattern, load_scene_from_args
from causticl.imageio import write_image
from causticl.rendering.sequence import render_sequence
from causticl.scene.checks import METHODS


def cmd_sequence(args) -> int:
    check_frame_pattern(args.output)
    scene = load_scene_from_args(args)
    for w in scene.warnings:
        print(f"causticl: warning: {w}", file=sys.stderr)
    stats_file = open(args.stats, "w") if args.stats else None
    interrupted = [False]

    def on_frame(f, result):
        s = result.stats
        meta = {k: s[k] for k in ("method", "spp", "time_s", "seed", "version", "scene", "frame")}
        write_image(args.output % f, result.image, metadata=meta)
        if stats_file is not None:
            stats_file.write(json.dumps(s, default=float) + "\n")
            stats_file.flush()
        interrupted[0] = result.interrupted

    try:
        render_sequence(
            scene,
            args.frames,
            method=args.method,
            temporal=args.temporal,
            spp=args.spp,
            time=args.time,
            device=args.device,
            seed=args.seed,
            progress=not args.quiet,
            on_frame=on_frame,
            start=args.start,
            keep_stats=False,  # each frame's stats are written as they come
        )
    finally:
        if stats_file is not None:
            stats_file.close()
    return EXIT_INTERRUPTED if interrupted[0] else EXIT_OK


def register(sub) -> None:
    p = sub.add_parser("sequence", help="render an animated sequence (temporal reuse with method reuse)")
    p.add_argument("scene")
    p.add_argument("--frames", type=int, required=True)
    p.add_argument("--start", type=int, default=0, help="first frame number")
    p.add_argument("-o", "--output", required=True, help="output pattern, e.g. out_%%04d.exr")
    p.add_argument("--method", choices=METHODS)
    g = p.add_mutually_exclusive_group()
    g.add_argument("--temporal", dest="temporal", action="store_true", default=None, help="merge each frame's path records into the next (reuse)")
    g.add_argument("--no-temporal", dest="temporal", action="store_false")
    b = p.add_mutually_exclusive_group()
    b.add_argument("--spp", type=int, help="samples per pixel per frame")
    b.add_argument("--time", type=float, help="seconds per frame")
    p.add_argument("--width", type=int)
    p.add_argument("--height", type=int)
    p.add_argument("--device")
    p.add_argument("--seed", type=int)
    p.add_argument("--stats", help="write one stats JSON object per frame (JSON lines)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE")
    p.add_argument("--quiet", action="store_true")
    add_allow_outside_paths(p)
    p.set_defaults(func=cmd_sequence)
