"""The command line's cluster options: `--workers N`, `--scheduler ADDRESS` on
`render` and `sequence`, `--chunk K` on `sequence`. Without them nothing here runs and Dask is
never imported; with them and no Dask, one line names the extra to install.

    register(render, sequence, load, code)      adds the options; routes `sequence` to the cluster
    render_function(args)                       engine.render's stand-in for `render`, or None
"""

from __future__ import annotations

import functools
import json
import sys

from causticl.commands.common import check_frame_pattern
from causticl.errors import InputError
from causticl.imageio import json_default
from causticl.rendering.cluster import DEFAULT_CHUNK, render_cluster, render_sequence_cluster, require_dask


def add_options(parser, chunk: bool = False) -> None:
    g = parser.add_argument_group("cluster (Dask; pip install \"causticl[cluster]\")")
    g.add_argument("--workers", type=int, metavar="N", help="render on a local Dask cluster of N worker processes")
    g.add_argument("--scheduler", metavar="ADDRESS", help="render on the Dask cluster whose scheduler is at ADDRESS (tcp://host:8786)")
    if chunk:
        g.add_argument("--chunk", type=int, metavar="K", help="frames per task (consecutive, temporal reuse within it; default 8)")


def wanted(args) -> bool:
    return bool(getattr(args, "workers", None) or getattr(args, "scheduler", None))


def _check(args) -> None:
    if args.workers is not None and args.workers < 1:
        raise InputError(f"--workers: {args.workers} must be at least 1")
    if args.workers is not None and args.scheduler:
        raise InputError("--workers and --scheduler: give one (--workers starts a local cluster, --scheduler joins one)")

    require_dask()


def render_function(args):
    """engine.render's cluster stand-in (same arguments) when --workers/--scheduler is given."""
    if not wanted(args):
        return None
    _check(args)
    if getattr(args, "split_devices", None):
        raise InputError("--split-devices: not with --workers (each worker renders on its own device)")

    return functools.partial(render_cluster, workers=args.workers, scheduler=args.scheduler)


def cmd_sequence_cluster(args, load, exit_interrupted: int) -> int:
    """`causticl sequence ... --workers N`: the workers write the frames; the stats lines are
    written here, in frame order, once the job has ended (or been interrupted). load(args): the
    CLI's scene loader."""

    _check(args)
    check_frame_pattern(args.output)
    scene = load(args)
    for w in scene.warnings:
        print(f"causticl: warning: {w}", file=sys.stderr)
    out = render_sequence_cluster(
        scene, args.frames, args.output, chunk=args.chunk or DEFAULT_CHUNK, workers=args.workers, scheduler=args.scheduler,
        progress=not args.quiet, method=args.method, temporal=args.temporal, spp=args.spp, time=args.time,
        device=args.device, seed=args.seed, start=args.start,
    )
    if args.stats:
        with open(args.stats, "w") as f:
            for s in out["frames"]:
                f.write(json.dumps(s, default=json_default) + "\n")
    if not args.quiet:
        c = out["cluster"]
        print(f"{len(out['frames'])} frames on {c['workers']} workers, {c['tasks']} tasks, {c['retries']} retries, {c['bytes_sent']} bytes sent", file=sys.stderr)
    return exit_interrupted if out["interrupted"] else 0


def _route(local, load, exit_interrupted, args) -> int:
    return cmd_sequence_cluster(args, load, exit_interrupted) if wanted(args) else local(args)


def register(render_parser, sequence_parser, load, exit_interrupted: int) -> None:
    """Adds the options; `sequence` with them goes to cmd_sequence_cluster (load: the CLI's
    scene loader; exit_interrupted: its exit status for Ctrl-C)."""
    add_options(render_parser)
    add_options(sequence_parser, chunk=True)
    local = sequence_parser.get_default("func")
    sequence_parser.set_defaults(func=functools.partial(_route, local, load, exit_interrupted))
