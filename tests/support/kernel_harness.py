"""Builds small test kernels against the real kernel headers and runs them on numpy arrays."""

from __future__ import annotations

import numpy as np
import pyopencl as cl

from causticl.opencl import program


def build(cl_env, source: str, defines: dict | None = None, name: str = "test_kernel.cl", generated: dict | None = None):
    device, ctx, _ = cl_env
    return program.build(ctx, device, [(name, source)], defines or {}, generated=generated)


def run(cl_env, built, kernel: str, global_size: int, *args):
    """Runs `kernel` over `global_size` work-items; numpy array args are copied in and back out."""
    device, ctx, queue = cl_env
    mf = cl.mem_flags
    bufs, cl_args = [], []
    for a in args:
        if isinstance(a, np.ndarray):
            buf = cl.Buffer(ctx, mf.READ_WRITE | mf.COPY_HOST_PTR, hostbuf=a if a.nbytes else np.zeros(1, a.dtype))
            bufs.append((buf, a))
            cl_args.append(buf)
        else:
            cl_args.append(a)
    k = built.kernel(kernel)
    gs = (global_size + program.LOCAL_SIZE - 1) // program.LOCAL_SIZE * program.LOCAL_SIZE
    k(queue, (gs,), (program.LOCAL_SIZE,), *cl_args)
    for buf, a in bufs:
        if a.nbytes:
            cl.enqueue_copy(queue, a, buf)
    queue.finish()
