"""One OpenCL context and in-order queue per device, made once per process."""

from __future__ import annotations

import pyopencl as cl

from .device import Device
from .errors import DeviceError

_CONTEXTS: dict[int, tuple[cl.Context, cl.CommandQueue]] = {}


def context_and_queue(device: Device) -> tuple[cl.Context, cl.CommandQueue]:
    key = id(device.cl_device)
    if key not in _CONTEXTS:
        try:
            ctx = cl.Context([device.cl_device])
            queue = cl.CommandQueue(ctx, device.cl_device)
        except cl.Error as exc:
            raise DeviceError(f"cannot open device '{device.name}': {exc}") from exc
        _CONTEXTS[key] = (ctx, queue)
    return _CONTEXTS[key]
