"""causticl: caustics rendering in OpenCL C, specular manifold sampling with path reuse.

    scene = causticl.load_scene("ring", width=360, height=270)
    result = causticl.render(scene, method="reuse", time=60.0)
    causticl.write_image("out.exr", result.image)
"""

from causticl.opencl.cache import configure_pocl_cache
from causticl.opencl.icd import configure_icd_loader

configure_pocl_cache()  # before anything imports pyopencl and starts PoCL
configure_icd_loader()  # before pyopencl starts its ICD loader: runtimes installed by pip

from causticl.errors import CausticlError, DeviceError, InputError  # noqa: E402
from causticl.version import __version__  # noqa: E402

# The API entry points import the OpenCL stack lazily, so `import causticl` stays cheap.
_LAZY = {
    "load_scene": ("scene", "load_scene"),
    "render": ("rendering.engine", "render"),
    "RenderResult": ("rendering.engine", "RenderResult"),
    "write_image": ("imageio", "write_image"),
    "read_image": ("imageio", "read_image"),
}


def __getattr__(name):
    import importlib

    if name in _LAZY:
        module, attr = _LAZY[name]
        return getattr(importlib.import_module(f".{module}", __name__), attr)
    if name == "manifold":
        return importlib.import_module(".manifold", __name__)
    raise AttributeError(f"module 'causticl' has no attribute {name!r}")


__all__ = ["CausticlError", "DeviceError", "InputError", "load_scene", "render", "write_image", "read_image", "__version__"]
