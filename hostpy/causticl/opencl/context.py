"""One OpenCL context and in-order queue per device, made once per process."""

from __future__ import annotations

import pyopencl as cl

from causticl.errors import DeviceError
from causticl.opencl.device import Device

# Keyed by the OpenCL device handle; the entry keeps the device alive so the handle is not reused.
_CONTEXTS: dict[int, tuple[cl.Context, cl.CommandQueue, cl.Device]] = {}


def context_and_queue(device: Device) -> tuple[cl.Context, cl.CommandQueue]:
    key = device.cl_device.int_ptr
    if key not in _CONTEXTS:
        try:
            ctx = cl.Context([device.cl_device])
            queue = cl.CommandQueue(ctx, device.cl_device)
        except cl.Error as exc:
            raise DeviceError(f"cannot open device '{device.name}': {exc}") from exc
        _CONTEXTS[key] = (ctx, queue, device.cl_device)
    return _CONTEXTS[key][:2]
