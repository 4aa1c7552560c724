"""`causticl warm`: build the programs of scenes ahead of time, so that a render starts at once.

Two costs make a cold first render slow, and both land in caches that later processes reuse:
1. the OpenCL program build (source to the driver's binary), cached in causticl's program
   cache (causticl.opencl.cache);
2. on PoCL, the native code of each kernel, generated at the kernel's first launch for a given
   work-group size and kept in PoCL's kernel cache (POCL_CACHE_DIR, which causticl.opencl.cache points
   into causticl's cache folder). Without it the first pass of a render pays about a second per
   kernel inside the render's own time (bench/specialization.py measures it).

Each (scene, method) program is built through engine.build_program, the build step of a render
itself, so the cache keys match those of the render. The first launches then come from one real
render of the scene at WARM_SIDE x WARM_SIDE pixels and one sample per pixel: it runs every
kernel the method launches (BVH builder included) with the render's own work-group size, and PoCL
does not key its native code on the image size.
"""

from __future__ import annotations

import time
from collections.abc import Iterator

from causticl.errors import InputError
from causticl.opencl.context import context_and_queue
from causticl.opencl.device import select_devices
from causticl.rendering import engine
from causticl.scene import load_scene
from causticl.scene.checks import METHODS

# Side of the image of the priming render: one work-group of pixels (program.LOCAL_SIZE = 64).
WARM_SIDE = 8


def warm(
    name_or_path,
    methods=("pt", "sms", "reuse"),
    device=None,
    *,
    launch: bool = True,
    caustics_layer: bool = False,
    walk_fp64: bool = False,
    overrides: dict | None = None,
) -> Iterator[str]:
    """Builds the programs of `name_or_path` (a built-in scene name or a scene file) for each of
    `methods` on each device `device` selects (the --device syntax; None: the default device).

    Yields lines of progress as the work goes (`list(warm(...))` collects them): one "compiling
    kernels for <device>..." line per device, then per method the build time, whether the program
    came from the cache, and with `launch` the time of the first launch of its kernels (PoCL's
    native code). A method whose program is one already built (a scene without specular casters
    renders every method with the path tracer's program) is said so and not launched again.
    caustics_layer / walk_fp64 / overrides select the same variant as the render options
    --caustics / --fp64 / --set would.
    """
    methods = [methods] if isinstance(methods, str) else list(methods)
    for m in methods:
        if m not in METHODS:
            raise InputError(f"--methods: unknown method '{m}' (choose from {', '.join(METHODS)})")
    scene = load_scene(name_or_path, width=WARM_SIDE, height=WARM_SIDE, **(overrides or {}))
    variant = {"caustics_layer": caustics_layer, "walk_fp64": walk_fp64}
    for dev in select_devices(device):
        yield f"compiling kernels for {dev.name}..."
        ctx, _ = context_and_queue(dev)
        built_for: dict[str, str] = {}
        for method in methods:
            features, _, built = engine.build_program(scene, method, dev, ctx, **variant)
            label = f"  {scene.name} {method}:"
            if built.key in built_for:
                yield f"{label} same program as {built_for[built.key]}"
                continue
            built_for[built.key] = method
            line = f"{label} {'cached' if built.cache_hit else 'compiled'} in {built.build_s:.2f} s ({len(features.names)} switches)"
            if launch:
                line += f", first launch {prime(scene, method, dev, **variant):.2f} s"
            yield line


def prime(scene, method: str, dev, **variant) -> float:
    """Seconds of one render of `scene` (small) at one sample per pixel: what launching each of
    the method's kernels for the first time costs when their native code is not yet cached."""
    t0 = time.perf_counter()
    sess = engine.open_session(scene, method, dev, log=lambda msg: None, **variant)
    engine.run_passes(sess, spp=1, seed=0)
    return time.perf_counter() - t0 - sess.built.build_s
