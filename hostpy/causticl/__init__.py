"""causticl: caustics rendering in OpenCL C, specular manifold sampling with path reuse.

    scene = causticl.load_scene("ring", width=360, height=270)
    result = causticl.render(scene, method="reuse", time=60.0)
    causticl.write_image("out.exr", result.image)
"""

from .cache import configure_pocl_cache

configure_pocl_cache()  # before anything imports pyopencl and starts PoCL

__version__ = "0.1.0"

from .errors import CausticlError, DeviceError, InputError  # noqa: E402


def __getattr__(name):
    # The API entry points import the OpenCL stack lazily, so `import causticl` stays cheap.
    if name == "load_scene":
        from .scene import load_scene

        return load_scene
    if name in ("render", "RenderResult"):
        from . import render as _render

        return getattr(_render, name)
    if name in ("write_image", "read_image"):
        from . import imageio as _imageio

        return getattr(_imageio, name)
    if name == "manifold":
        import importlib

        return importlib.import_module(".manifold", __name__)
    raise AttributeError(f"module 'causticl' has no attribute {name!r}")


__all__ = ["CausticlError", "DeviceError", "InputError", "load_scene", "render", "write_image", "read_image", "__version__"]
