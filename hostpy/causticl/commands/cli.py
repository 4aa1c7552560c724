"""The `causticl` command line. Exit status (commands.common): 0 done, 2 bad usage or input,
3 device or kernel-build failure, 130 interrupted (the partial image and stats still written).

Subcommands of their own modules (sequence, compare, bench) each have register(subparsers),
whose parsers set `func` to a function(args) -> exit status.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import warnings
from pathlib import Path

from causticl.commands import bench_devices, cluster_options, compare, outputs, sequence, warm
from causticl.commands.common import (
    EXIT_DEVICE,
    EXIT_INPUT,
    EXIT_INTERRUPTED,
    EXIT_OK,
    add_allow_outside_paths,
    load_scene_from_args,
    write_json,
)
from causticl.errors import CausticlError, InputError, InputWarning
from causticl.opencl import cache
from causticl.opencl.device import list_devices
from causticl.rendering import engine
from causticl.rendering.checkpoint import checkpoint_path
from causticl.scene import scenes
from causticl.scene.checks import METHODS
from causticl.scene.infer import describe_inference
from causticl.scene.precision import float32_walk_warning

# Modules that add subcommands of their own (module docstring).
COMMAND_MODULES = (sequence, compare, bench_devices)


def cmd_devices(args) -> int:
    devs = [d.info() for d in list_devices()]
    if args.json:
        print(json.dumps({"devices": devs}, indent=2))
    else:
        for d in devs:
            mem = d["global_mem_bytes"] / 2**30
            print(f"{d['spec']:>5}  {d['name']}  [{d['platform']}]")
            print(
                f"       {d['type']}, {d['compute_units']} compute units, {mem:.1f} GiB, "
                f"max alloc {d['max_alloc_bytes'] / 2**30:.1f} GiB, local {d['local_mem_bytes'] // 1024} KiB, "
                f"fp64 {'yes' if d['fp64'] else 'no'}, driver {d['driver']}, {d['version']}"
            )
    return EXIT_OK


def cmd_scenes(args) -> int:
    for name in scenes():
        print(name)
    return EXIT_OK


def _check_render_args(args, out: Path, ckpt: Path) -> None:
    """The options a render cannot honour, and its outputs, refused before anything is built."""
    for name in ("width", "height"):
        v = getattr(args, name)
        if v is not None and v < 1:
            raise InputError(f"--{name} {v}: expected a number of pixels, 1 or more")
    if args.split_devices is not None and args.split_devices < 1:
        raise InputError(f"--split-devices {args.split_devices}: expected a number of sub-devices, 1 or more")
    if args.device is not None and not args.device.replace(",", "").strip():
        raise InputError(f"--device {args.device!r}: names no device (give cpu, gpu, P:D, part of a platform or device name (intel, pocl, oclgrind), a comma list, or all)")
    if args.checkpoint is not None and not (args.checkpoint >= 0 and math.isfinite(args.checkpoint)):
        raise InputError(f"--checkpoint {args.checkpoint}: expected a number of seconds, 0 or more (0: after every pass)")
    if args.resume and not ckpt.exists():
        raise InputError(f"--resume: no checkpoint {ckpt} (render with --checkpoint SECONDS first)")
    outputs.check_image_output(out)
    if args.caustics and out.suffix.lower() != ".exr":
        outputs.check_writable(caustics_path(out), "--caustics")
    if args.stats:
        outputs.check_writable(args.stats, "--stats")
    if args.checkpoint is not None:
        outputs.check_writable(ckpt, "--checkpoint")


def caustics_path(out: Path) -> Path:
    return out.with_name(out.stem + "_caustics" + out.suffix)


def _write_results(args, out: Path, result) -> bool:
    """The image, its caustics layer and the stats; False when one of them could not be written
    (the image then saved under a fallback name, see commands.outputs)."""
    log = lambda msg: print(msg, file=sys.stderr)  # noqa: E731
    meta = {k: result.stats[k] for k in ("method", "spp", "time_s", "seed", "version", "scene")}
    meta["device"] = result.stats["device"]["name"]
    layers = {name: img for name, img in (("caustics", result.caustic), ("clamped", result.clamped)) if img is not None} or None
    ok = outputs.save_image(out, result.image, metadata=meta, exposure=args.exposure, layers=layers, log=log)
    if result.caustic is not None and out.suffix.lower() != ".exr":
        ok = outputs.save_image(caustics_path(out), result.caustic, metadata=meta, exposure=args.exposure, layers=None, log=log) and ok
    if args.stats:
        try:
            write_json(args.stats, result.stats)
        except OSError as e:
            log(f"causticl: error: cannot write the stats {args.stats}: {e.strerror or e}")
            ok = False
    return ok


def cmd_render(args) -> int:
    out = Path(args.output) if args.output else None
    if out is not None:
        _check_render_args(args, out, checkpoint_path(out))
    scene = load_scene_from_args(args)
    if out is None:
        out = Path(f"{scene.name}.exr")
        _check_render_args(args, out, checkpoint_path(out))
    ckpt = checkpoint_path(out)
    if args.verbose:
        for line in describe_inference(scene):
            print(line, file=sys.stderr)
    for w in scene.warnings:
        print(f"causticl: warning: {w}", file=sys.stderr)
    walk_warning = float32_walk_warning(scene) if (args.method or scene.render.method) != "pt" and not args.fp64 else None
    if walk_warning:
        # Printed once here as a line of the CLI's own; the engine's Python warning is the API's.
        print(f"causticl: warning: {walk_warning}", file=sys.stderr)
        warnings.filterwarnings("ignore", message="float32 cannot resolve", category=RuntimeWarning)
    result = (cluster_options.render_function(args) or engine.render)(
        scene,
        method=args.method,
        spp=args.spp,
        time=args.time,
        device=args.device,
        seed=args.seed,
        reference=args.reference,
        progress=not args.quiet,
        caustics_layer=args.caustics,
        walk_fp64=args.fp64,
        verbose=args.verbose,
        checkpoint=(ckpt, args.checkpoint) if args.checkpoint is not None else None,
        resume=ckpt if args.resume else None,
        split_devices=args.split_devices,
    )
    try:
        written = _write_results(args, out, result)
    except Exception as exc:  # after an interruption, whatever else fails, the status says so
        if not result.interrupted:
            raise
        print(f"causticl: error: {type(exc).__name__}: {exc}", file=sys.stderr)
        written = False
    if written and (args.checkpoint is not None or args.resume) and not result.interrupted and ckpt.exists():
        ckpt.unlink()  # the finished image supersedes it
    if not args.quiet:
        s = result.stats
        msg = f"{out}: {s['width']}x{s['height']}, {s['spp']} spp, {s['time_s']:.2f} s render, {s['build_s']:.2f} s build"
        if "error" in s:
            msg += f", RMSE {s['error']['rmse']:.5g}"
        if result.interrupted:
            msg += ", interrupted"
        print(msg, file=sys.stderr)
    if result.interrupted:
        return EXIT_INTERRUPTED
    return EXIT_OK if written else EXIT_INPUT


def cmd_cache(args) -> int:
    if args.action == "info":
        info = cache.info()
        print(f"path:      {info['path']}")
        print(f"programs:  {info['programs']} ({info['program_bytes'] / 2**20:.1f} MiB)")
        print(f"pocl:      {info['pocl_path']} ({info['pocl_files']} files, {info['pocl_bytes'] / 2**20:.1f} MiB)")
        print(f"total:     {info['total_bytes'] / 2**20:.1f} MiB")
        if info["pocl_in_use"] != info["pocl_path"]:
            print(f"note:      PoCL uses POCL_CACHE_DIR={info['pocl_in_use']} (yours: neither counted nor cleared)")
    else:
        freed = cache.clear()
        print(f"cleared {freed / 2**20:.1f} MiB")
    return EXIT_OK


def cmd_warm(args) -> int:
    for name in args.scenes:
        for line in warm.warm(name, methods=args.methods.split(","), device=args.device):
            print(line)
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="causticl", description="Caustics renderer (OpenCL): SMS with spatial and temporal path reuse")
    sub = p.add_subparsers(dest="command", required=True)

    d = sub.add_parser("devices", help="list OpenCL devices")
    d.add_argument("--json", action="store_true")
    d.set_defaults(func=cmd_devices)

    s = sub.add_parser("scenes", help="list built-in scenes")
    s.set_defaults(func=cmd_scenes)

    r = sub.add_parser("render", help="render a still image")
    r.add_argument("scene", help="built-in scene name or a .toml / Mitsuba .xml file")
    r.add_argument("-o", "--output", help="output image (.exr linear float, .png preview)")
    r.add_argument("--method", choices=METHODS)
    budget = r.add_mutually_exclusive_group()
    budget.add_argument("--spp", type=int, help="samples per pixel")
    budget.add_argument("--time", type=float, help="render time budget in seconds")
    r.add_argument("--width", type=int)
    r.add_argument("--height", type=int)
    r.add_argument("--device", help="cpu, gpu, P:D, part of a platform or device name (intel, pocl, oclgrind), a comma list, or all")
    r.add_argument("--seed", type=int)
    r.add_argument("--stats", help="write the stats JSON here")
    r.add_argument("--reference", help="reference EXR: adds RMSE along the render to the stats")
    r.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scene or method parameter")
    r.add_argument("--quiet", action="store_true")
    r.add_argument("--verbose", action="store_true", help="print inferred tags, the feature set and the memory plan")
    r.add_argument("--caustics", action="store_true", help="also write the caustics-only layer")
    r.add_argument("--exposure", type=float, default=0.0, help="PNG exposure in stops")
    r.add_argument("--fp64", action="store_true", help="float64 manifold walk (devices with cl_khr_fp64)")
    r.add_argument("--checkpoint", type=float, metavar="SECONDS", help="save the film every SECONDS (and on interruption) beside the output")
    r.add_argument("--resume", action="store_true", help="continue from the output's checkpoint")
    add_allow_outside_paths(r)
    r.add_argument("--split-devices", type=int, metavar="N", help="split each selected CPU device into N sub-devices that render together")
    r.set_defaults(func=cmd_render)

    c = sub.add_parser("cache", help="the kernel build cache")
    c.add_argument("action", choices=["info", "clear"])
    c.set_defaults(func=cmd_cache)

    w = sub.add_parser("warm", help="build the programs of scenes ahead of time")
    w.add_argument("scenes", nargs="+")
    w.add_argument("--methods", default="pt,sms,reuse")
    w.add_argument("--device")
    w.set_defaults(func=cmd_warm)
    for module in COMMAND_MODULES:
        module.register(sub)
    cluster_options.register(r, sub.choices["sequence"], load_scene_from_args, EXIT_INTERRUPTED)
    return p


def _interrupt_on_sigterm() -> None:
    # A render stopped by its job manager finishes like Ctrl-C: partial image, stats, checkpoint.
    def handler(signum, frame):
        raise KeyboardInterrupt

    try:
        signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not the main thread (embedded use)
        pass


def _print_input_warnings() -> None:
    """InputWarnings (causticl.errors) as one `causticl: warning:` line each, as scene warnings."""
    shown = warnings.showwarning

    def show(message, category, filename, lineno, file=None, line=None):
        if issubclass(category, InputWarning):
            print(f"causticl: warning: {message}", file=sys.stderr)
        else:
            shown(message, category, filename, lineno, file, line)

    warnings.showwarning = show


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    _interrupt_on_sigterm()
    _print_input_warnings()
    try:
        return int(args.func(args) or EXIT_OK)
    except CausticlError as exc:
        print(f"causticl: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("causticl: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except MemoryError:
        print("causticl: error: out of host memory", file=sys.stderr)
        return EXIT_DEVICE
    except Exception as exc:
        # A driver failure the layers below did not translate (an allocation or a launch that
        # fails mid-render): a device failure, exit 3, one line, not a traceback.
        if type(exc).__module__.split(".")[0] != "pyopencl":
            raise
        detail = " ".join(str(exc).split())
        print(f"causticl: error: OpenCL: {type(exc).__name__}: {detail}", file=sys.stderr)
        return EXIT_DEVICE


if __name__ == "__main__":
    sys.exit(main())
