"""Builds OpenCL programs from `kernels/` for one device and one feature set, through the cache.

The cache key holds the device name, platform and driver versions, the build options and the
assembled source (after includes and conditionals), so that a driver update, an option change
or a header edit each yield a new entry and a stale binary is never loaded.
"""

from __future__ import annotations

import os
import re
import time
from dataclasses import dataclass

import pyopencl as cl

from causticl.errors import DeviceError
from causticl.opencl import cache
from causticl.opencl.device import Device, traversal_defines
from causticl.opencl.kernelsrc import assemble

# One work-group size for every kernel: on PoCL each new local size costs about a second of
# native code generation on first launch, and 64 suits GPUs of every vendor.
LOCAL_SIZE = 64

_BASE_OPTIONS = ("-cl-std=CL1.2",)
# clang prints "file:line:col: error: msg"; PoCL's log "error: file:line:col: msg".
_ERROR_LINE = re.compile(r"^(?:error: )?([^\s:]+):(\d+):(\d+): (?:error: )?(.*)$", re.M)


@dataclass
class BuiltProgram:
    program: cl.Program
    device: Device
    key: str
    source: str
    options: list[str]
    build_s: float
    cache_hit: bool
    files: list[str]

    def kernel(self, name: str) -> cl.Kernel:
        # One Kernel object per name: pyopencl warns about (and pays for) repeated retrieval.
        if not hasattr(self, "_kernels"):
            self._kernels = {}
        if name not in self._kernels:
            self._kernels[name] = cl.Kernel(self.program, name)
        return self._kernels[name]


def device_defines(device: Device) -> dict[str, int]:
    """Switches that depend on the device, not the scene: which math forms are fast there."""
    d = {"LOCAL_SIZE": LOCAL_SIZE}
    if device.is_pocl:
        d["CAUSTICL_POCL"] = 1
    if device.has_fp64:
        d["CAUSTICL_HAS_FP64"] = 1
    if device.is_simulator:
        d["CAUSTICL_OCLGRIND"] = 1
    d.update(traversal_defines(device))
    return d


def device_options(device: Device) -> list[str]:
    """Compiler options that depend on the device. Oclgrind 21.10's interpreter lacks the
    llvm.experimental.noalias.scope.decl intrinsic that LLVM's inliner emits for the result
    pointer of an inlined struct-returning function (reuse.cl's request_rng made reuse_record
    unloadable); unoptimized, only always_inline functions are inlined, and CAUSTICL_OCLGRIND
    drops always_inline from SIMD_SAFE_INLINE (common/math.h)."""
    return ["-cl-opt-disable"] if device.is_simulator else []


def first_error(log: str) -> str:
    m = _ERROR_LINE.search(log)
    if m:
        return f"{m.group(1)}:{m.group(2)}: error: {m.group(4)}"
    lines = [ln for ln in log.splitlines() if ln.strip()]
    return lines[0] if lines else "unknown build error"


def build(
    context: cl.Context,
    device: Device,
    entries: list[str],
    defines: dict[str, str | int],
    use_cache: bool = True,
    generated: dict[str, str] | None = None,
) -> BuiltProgram:
    all_defines = {**device_defines(device), **defines}
    asm = assemble(entries, all_defines, generated=generated)
    options = list(_BASE_OPTIONS) + device_options(device) + [f"-D{k}={v}" for k, v in sorted(all_defines.items())]
    d = device.cl_device
    key = cache.program_key(
        [d.name, d.vendor, d.platform.name, d.platform.version, d.driver_version, d.version, " ".join(options), asm.source]
    )
    t0 = time.perf_counter()
    with cache.build_lock():
        program, cache_hit = _build_locked(context, device, key, asm.source, options, use_cache)
    return BuiltProgram(program, device, key, asm.source, options, time.perf_counter() - t0, cache_hit, asm.files)


def _build_from_source(context: cl.Context, device: Device, source: str, options: list[str]) -> cl.Program:
    d = device.cl_device
    try:
        return cl.Program(context, source).build(options=options, devices=[d])
    except cl.RuntimeError as exc:
        if not _pocl_cache_vanished():
            raise DeviceError(f"kernel build failed for {device.name}: {first_error(str(exc))}") from exc
    # PoCL's cache folder was removed while it compiled into it (a `cache clear` by a process
    # that does not lock): the source is fine, so build it once more into a new folder.
    try:
        return cl.Program(context, source).build(options=options, devices=[d])
    except cl.RuntimeError as exc:
        raise DeviceError(f"kernel build failed for {device.name}: {first_error(str(exc))}") from exc


def _pocl_cache_vanished() -> bool:
    """True (and the folder made again) when PoCL's cache folder no longer exists."""
    folder = os.environ.get("POCL_CACHE_DIR")
    if not folder or os.path.isdir(folder):
        return False
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError:
        pass
    return True


def _build_locked(context, device: Device, key: str, source: str, options: list[str], use_cache: bool):
    d = device.cl_device
    binary = cache.load_binary(key) if use_cache else None
    program = None
    cache_hit = False
    if binary is not None:
        try:
            program = cl.Program(context, [d], [binary]).build(options=options)
            cache_hit = True
        except cl.Error:
            program = None  # a binary the driver no longer accepts: rebuild from source
    if program is None:
        program = _build_from_source(context, device, source, options)
        if use_cache:
            try:
                bins = program.get_info(cl.program_info.BINARIES)
                if bins and bins[0]:
                    cache.store_binary(key, bytes(bins[0]))
            except cl.Error:
                pass
    return program, cache_hit
