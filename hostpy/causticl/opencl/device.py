"""OpenCL platforms and devices: listing, selection by the `--device` spec, CPU fission.

A device spec is `cpu`, `gpu`, `P:D` (platform and device index), part of a platform name
(`intel`, `pocl`, `oclgrind`, `nvidia`: that platform's first device), part of a device name, a
comma-separated list of those, or `all`. The default comes from `CAUSTICL_DEVICE`, else the first
GPU, else the first CPU. Simulators (Oclgrind, which reports every device type) are never chosen
unless named: not by default, not by `cpu`, `gpu` or `all`; among CPUs PoCL comes first.
"""

from __future__ import annotations

import os
import platform
from dataclasses import dataclass, field
from functools import lru_cache

import pyopencl as cl

from causticl.errors import DeviceError, InputError

DEVICE_ENV = "CAUSTICL_DEVICE"
# Platform names (lower case) of simulators: correct but thousands of times slower than a device.
SIMULATOR_PLATFORMS = ("oclgrind",)
# Spec words for platforms whose name does not contain them.
PLATFORM_ALIASES = {"pocl": "portable computing language"}
# Platforms the `portability` extra installs, by the spec word that names them: asked for and
# absent, the error names the extra.
EXTRA_PLATFORMS = {"intel": "intel(r) opencl", "oclgrind": "oclgrind"}
PORTABILITY_EXTRA = 'pip install "causticl[portability]"'


def _is_pocl(platform: cl.Platform) -> bool:
    return "portable computing language" in platform.name.lower() or "pocl" in platform.version.lower()


@dataclass
class Device:
    """One OpenCL device as causticl uses it: the handle plus what the build and plan need."""

    cl_device: cl.Device
    platform_index: int
    device_index: int
    sub_index: int | None = None  # set for a sub-device made by fission
    parent: "Device | None" = field(default=None, repr=False)

    @property
    def platform(self) -> cl.Platform:
        return self.cl_device.platform

    @property
    def name(self) -> str:
        n = self.cl_device.name.strip()
        return n if self.sub_index is None else f"{n} [sub {self.sub_index}]"

    @property
    def is_pocl(self) -> bool:
        return _is_pocl(self.platform)

    @property
    def is_simulator(self) -> bool:
        return any(n in self.platform.name.lower() for n in SIMULATOR_PLATFORMS)

    @property
    def is_cpu(self) -> bool:
        return bool(self.cl_device.type & cl.device_type.CPU)

    @property
    def is_gpu(self) -> bool:
        return bool(self.cl_device.type & cl.device_type.GPU)

    @property
    def has_fp64(self) -> bool:
        return "cl_khr_fp64" in self.cl_device.extensions or self.cl_device.double_fp_config != 0

    @property
    def spec(self) -> str:
        s = f"{self.platform_index}:{self.device_index}"
        return s if self.sub_index is None else f"{s}.{self.sub_index}"

    def info(self) -> dict:
        d = self.cl_device
        return {
            "spec": self.spec,
            "name": self.name,
            "vendor": d.vendor.strip(),
            "platform": self.platform.name.strip(),
            "version": d.version.strip(),
            "driver": d.driver_version.strip(),
            "type": cl.device_type.to_string(d.type),
            "compute_units": int(d.max_compute_units),
            "global_mem_bytes": int(d.global_mem_size),
            "local_mem_bytes": int(d.local_mem_size),
            "max_alloc_bytes": int(d.max_mem_alloc_size),
            "max_work_group_size": int(d.max_work_group_size),
            "fp64": self.has_fp64,
        }

    def stats_info(self) -> dict:
        """The `device` block of the stats JSON: what identifies the device and its driver."""
        d = self.cl_device
        return {
            "name": self.name,
            "platform": self.platform.name.strip(),
            "version": d.version.strip(),
            "driver": d.driver_version.strip(),
        }


@lru_cache(maxsize=1)
def _host_has_avx() -> bool:
    if platform.machine().lower() not in ("x86_64", "amd64"):
        return False
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("flags"):
                    return " avx " in f" {line.split(':', 1)[1].strip()} "
    except OSError:
        pass
    return False


def traversal_defines(device: Device) -> dict[str, int]:
    """Traversal switches that depend on the device rather than the scene.

    CAUSTICL_X86_AVX: the child-mask extraction of the 8-wide node test becomes one vmovmskps
    (10% faster where node tests dominate), and pushed children are prefetched (10-20% on
    incoherent rays). Only for PoCL CPU devices on an x86-64 host with AVX, where PoCL compiles
    for the host CPU and all address spaces are one; elsewhere the portable forms are used.
    """
    if device.is_pocl and device.is_cpu and _host_has_avx():
        return {"CAUSTICL_X86_AVX": 1}
    return {}


def list_devices() -> list[Device]:
    try:
        platforms = cl.get_platforms()
    except cl.Error as exc:  # no ICD at all
        raise DeviceError(f"no OpenCL platform found ({exc})") from exc
    out: list[Device] = []
    for pi, p in enumerate(platforms):
        try:
            devs = p.get_devices()
        except cl.Error:
            continue
        for di, d in enumerate(devs):
            out.append(Device(d, pi, di))
    return out


def _preferred(devices: list[Device]) -> list[Device]:
    """Real devices in the default order: GPUs, then CPUs (PoCL first), then the rest."""
    real = [d for d in devices if not d.is_simulator]
    gpus = [d for d in real if d.is_gpu]
    cpus = sorted((d for d in real if d.is_cpu and not d.is_gpu), key=lambda d: not d.is_pocl)
    return gpus + cpus + [d for d in real if d not in gpus and d not in cpus]


def _platform_matches(token: str, device: Device) -> bool:
    name = device.platform.name.lower()
    return token in name or PLATFORM_ALIASES.get(token, "\0") in name


def _match_one(token: str, devices: list[Device]) -> list[Device]:
    t = token.strip()
    low = t.lower()
    if low == "all":
        return [d for d in devices if not d.is_simulator]
    if low in ("cpu", "gpu"):
        want_gpu = low == "gpu"
        return [d for d in _preferred(devices) if (d.is_gpu if want_gpu else d.is_cpu)][:1]
    if ":" in t:
        a, _, b = t.partition(":")
        if a.isdigit() and b.isdigit():
            return [d for d in devices if d.platform_index == int(a) and d.device_index == int(b)]
    # A platform name first: on an Intel CPU, `intel` means Intel's runtime, not PoCL's device
    # named after the processor.
    by_platform = [d for d in devices if _platform_matches(low, d)]
    ordered = _preferred(devices) + [d for d in devices if d.is_simulator]
    return by_platform[:1] or [d for d in ordered if low in d.name.lower()][:1]


def _no_match_error(token: str, devices: list[Device]) -> InputError:
    low = token.lower()
    for word, platform_name in EXTRA_PLATFORMS.items():
        if word in low and not any(platform_name in d.platform.name.lower() for d in devices):
            return InputError(f"--device {token}: no {word} OpenCL platform is installed ({PORTABILITY_EXTRA} provides it)")
    names = ", ".join(f"{d.spec} {d.name} [{d.platform.name.strip()}]" for d in devices)
    return InputError(f"--device: no device matches '{token}' (available: {names})")


def default_devices(devices: list[Device]) -> list[Device]:
    """The device a render gets when none is named: the first of _preferred, never a simulator."""
    chosen = _preferred(devices)[:1]
    if not chosen:
        raise DeviceError("only a simulator was found (name it with --device oclgrind to render on it)")
    return chosen


def select_devices(spec: str | None = None, split_devices: int | None = None) -> list[Device]:
    """Devices for a render, in a stable order, after optional CPU fission."""
    if split_devices is not None and (isinstance(split_devices, bool) or not isinstance(split_devices, int) or split_devices < 1):
        raise InputError(f"--split-devices {split_devices!r}: expected a number of sub-devices, 1 or more")
    if spec is not None and (not isinstance(spec, str) or not spec.replace(",", "").strip()):
        raise InputError(f"--device {spec!r}: names no device (give cpu, gpu, P:D, part of a platform or device name (intel, pocl, oclgrind), a comma list, or all)")
    devices = list_devices()
    if not devices:
        raise DeviceError("no OpenCL device found (is pocl-binary-distribution installed?)")
    spec = spec or os.environ.get(DEVICE_ENV)
    chosen = default_devices(devices) if not spec else _match_spec(spec, devices)
    if not chosen:
        raise InputError(f"--device {spec!r}: names no device (give cpu, gpu, P:D, part of a platform or device name (intel, pocl, oclgrind), a comma list, or all)")
    if split_devices and split_devices > 1:
        chosen = [s for d in chosen for s in (split_cpu_device(d, split_devices) if d.is_cpu else [d])]
    return chosen


def _match_spec(spec: str, devices: list[Device]) -> list[Device]:
    chosen: list[Device] = []
    for tok in spec.split(","):
        if not tok.strip():
            continue
        found = _match_one(tok, devices)
        if not found:
            raise _no_match_error(tok.strip(), devices)
        for d in found:
            if d not in chosen:
                chosen.append(d)
    return chosen


_SUB_DEVICES: dict[tuple[int, int], list] = {}


def split_cpu_device(device: Device, n: int) -> list[Device]:
    """Fission of a CPU device into `n` sub-devices of equal compute units (made once per process:
    each sub-device then keeps its context, programs and caches)."""
    key = (device.cl_device.int_ptr, n)
    if key in _SUB_DEVICES:
        return [Device(s, device.platform_index, device.device_index, sub_index=i, parent=device) for i, s in enumerate(_SUB_DEVICES[key])]
    cu = device.cl_device.max_compute_units
    if n > cu:
        raise InputError(f"--split-devices {n}: device '{device.name}' has only {cu} compute units")
    per = cu // n
    try:
        subs = device.cl_device.create_sub_devices(
            [cl.device_partition_property.BY_COUNTS] + [per] * n + [cl.device_partition_property.BY_COUNTS_LIST_END]
        )
    except cl.Error as exc:
        raise DeviceError(f"device '{device.name}' cannot be split into {n} sub-devices ({exc})") from exc
    _SUB_DEVICES[key] = subs
    return [Device(s, device.platform_index, device.device_index, sub_index=i, parent=device) for i, s in enumerate(subs)]
