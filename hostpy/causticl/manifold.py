"""Batch manifold walks on the device, for kernel-level checks (the tests of tests/kernels).

    out = causticl.manifold.solve(scene, shading_points, light_points, init, caster="ring")

runs one walk per row: `init` is (N, 2) primary samples on the caster (the SMS seed) or
(N, K, 3) start positions of a K-vertex chain. The result holds `vertices` (N, K, 3; NaN beyond
a chain's length), `converged`, `iterations`, `failure` (a cause code, 0 for success; CAUSES
names them) and `chain_length`. `stall_steps` > 0 stops a walk whose residual has reached no
new low in that many iterations (as reuse's walks from records do), as a no_progress failure.
"""

from __future__ import annotations

import numpy as np
import pyopencl as cl

from causticl.errors import InputError
from causticl.integrators.base import global_size
from causticl.integrators.sms import CAUSES  # noqa: F401  (re-exported: the failure code names)
from causticl.opencl import program
from causticl.opencl.context import context_and_queue
from causticl.opencl.device import select_devices
from causticl.scene.model import Scene
from causticl.upload import scenegpu
from causticl.upload.features import derive_features

_CACHE: dict = {}


def _prepared(scene: Scene, device, walk_fp64: bool):
    dev = select_devices(device)[0] if not hasattr(device, "cl_device") else device
    key = (dev.spec, walk_fp64)
    # The scene object itself is kept and compared: an id() alone can be reused by a new object.
    if key not in _CACHE or _CACHE[key][0] is not scene:
        features = derive_features(scene, "sms", walk_fp64=walk_fp64)
        if not features.has("SMS"):
            raise InputError(f"scene '{scene.name}' has no specular caster to walk on")
        ctx, queue = context_and_queue(dev)
        host = scenegpu.host_scene(scene, features)
        built = program.build(
            ctx, dev, ["passes/manifold_solve.cl"], features.defines, generated={"generated/scene_args.h": scenegpu.scene_args_header(features)}
        )
        devscene = scenegpu.upload(host, features, ctx, dev)
        _CACHE.clear()
        _CACHE[key] = (scene, (ctx, queue, built, devscene, features))
    return _CACHE[key][1]


def caster_index(scene: Scene, caster) -> int:
    if caster is None:
        from causticl.scene.chains import caster_shapes

        cands = caster_shapes(scene)
        if len(cands) != 1:
            raise InputError(f"scene '{scene.name}' has {len(cands)} casters: name one with caster=")
        return cands[0]
    if isinstance(caster, (int, np.integer)):
        return int(caster)
    for i, s in enumerate(scene.shapes):
        if s.name == caster:
            return i
    raise InputError(f"caster '{caster}': no such shape in scene '{scene.name}'")


def _f4(a: np.ndarray) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    out = np.zeros(a.shape[:-1] + (4,), np.float32)
    out[..., : a.shape[-1]] = a
    return np.ascontiguousarray(out)


def solve(
    scene: Scene,
    shading_points,
    light_points,
    init,
    *,
    caster=None,
    constraint: str = "angle",
    twostage: bool = False,
    max_iterations: int = 20,
    stall_steps: int = 0,
    threshold: float = 1e-5,
    device=None,
    walk_fp64: bool = False,
) -> dict:
    ctx, queue, built, devscene, features = _prepared(scene, device, walk_fp64)
    x0 = np.asarray(shading_points, dtype=np.float64).reshape(-1, 3)
    xl = np.asarray(light_points, dtype=np.float64).reshape(-1, 3)
    init = np.asarray(init, dtype=np.float64)
    n = len(x0)
    if init.ndim == 2 and init.shape[1] == 2:
        mode, k = 0, 1
        init4 = np.zeros((n, 4), np.float32)
        init4[:, :2] = init
    elif init.ndim == 3 and init.shape[2] == 3:
        mode, k = 1, init.shape[1]
        init4 = _f4(init).reshape(n * k, 4)
    else:
        raise InputError("init: expected (N, 2) primary samples or (N, K, 3) vertex positions")
    mc = features.max_chain
    mf = cl.mem_flags

    def buf(a):
        return cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=a)

    out_v = np.zeros((n, mc, 4), np.float32)
    out_i = np.zeros((n, 4), np.int32)
    bv = cl.Buffer(ctx, mf.WRITE_ONLY, out_v.nbytes)
    bi = cl.Buffer(ctx, mf.WRITE_ONLY, out_i.nbytes)
    built.kernel("manifold_solve")(
        queue,
        (global_size(n),),
        (program.LOCAL_SIZE,),
        *devscene.args,
        buf(_f4(x0)),
        buf(_f4(xl)),
        buf(init4),
        np.int32(mode),
        np.int32(k),
        np.int32(caster_index(scene, caster)),
        np.int32(constraint == "halfvector"),
        np.int32(twostage),
        np.int32(max_iterations),
        np.int32(stall_steps),
        np.float32(threshold),
        bv,
        bi,
        np.int32(n),
    )
    cl.enqueue_copy(queue, out_v, bv)
    cl.enqueue_copy(queue, out_i, bi)
    queue.finish()
    return {
        "vertices": out_v[:, : max(k, int(out_i[:, 2].max(initial=1))), :3].astype(np.float64),
        "converged": out_i[:, 0] == 0,
        "iterations": out_i[:, 1].copy(),
        "iterations_stage1": out_i[:, 3].copy(),
        "failure": out_i[:, 0].copy(),
        "chain_length": out_i[:, 2].copy(),
    }


def evaluate(scene: Scene, shading_points, light_points, vertices, *, constraint: str = "angle", device=None, walk_fp64: bool = False) -> dict:
    """Constraint values C (N, K, 2) and Jacobian blocks A, B, N (N, K, 2, 2) of the chain through
    the given vertex positions (N, K, 3), as the kernel computes them."""
    ctx, queue, built, devscene, _ = _prepared(scene, device, walk_fp64)
    x0 = np.asarray(shading_points, dtype=np.float64).reshape(-1, 3)
    xl = np.asarray(light_points, dtype=np.float64).reshape(-1, 3)
    v = np.asarray(vertices, dtype=np.float64)
    n, k = v.shape[:2]
    mf = cl.mem_flags

    def buf(a):
        return cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=a)

    out = np.zeros((n, k, 16), np.float32)
    err = np.zeros(n, np.int32)
    bo = cl.Buffer(ctx, mf.WRITE_ONLY, out.nbytes)
    be = cl.Buffer(ctx, mf.WRITE_ONLY, err.nbytes)
    built.kernel("manifold_eval")(
        queue,
        (global_size(n),),
        (program.LOCAL_SIZE,),
        *devscene.args,
        buf(_f4(x0)),
        buf(_f4(xl)),
        buf(_f4(v).reshape(n * k, 4)),
        np.int32(k),
        np.int32(constraint == "halfvector"),
        bo,
        be,
        np.int32(n),
    )
    cl.enqueue_copy(queue, out, bo)
    cl.enqueue_copy(queue, err, be)
    queue.finish()
    o = out.astype(np.float64)
    return {
        "C": o[..., 0:2],
        "A": o[..., 2:6].reshape(n, k, 2, 2),
        "B": o[..., 6:10].reshape(n, k, 2, 2),
        "N": o[..., 10:14].reshape(n, k, 2, 2),
        "error": err,
    }
