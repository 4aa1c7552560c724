"""Image files through OpenImageIO: linear float EXR (with render metadata) and PNG previews."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

from causticl.errors import InputError
from causticl.paths import new_file_mode

# The image formats write_image writes: linear float EXR, tone-mapped previews.
IMAGE_SUFFIXES = (".exr", ".png", ".jpg", ".jpeg")


# Image formats that store linear values; others (PNG, JPEG) hold sRGB-encoded ones.
LINEAR_IMAGE_SUFFIXES = (".exr", ".hdr", ".pfm")


def srgb_decode(x: np.ndarray) -> np.ndarray:
    """sRGB-encoded values in [0, 1] -> linear (the inverse of srgb_encode)."""
    x = np.clip(x, 0.0, 1.0)
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4)


def srgb_encode(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)


def tonemap(image: np.ndarray, exposure: float = 0.0) -> np.ndarray:
    """Linear RGB -> 8-bit sRGB with an exposure in stops (clipped, no curve: what you rendered)."""
    scaled = np.nan_to_num(image.astype(np.float64), nan=0.0, posinf=0.0, neginf=0.0) * (2.0**exposure)
    return np.round(srgb_encode(scaled) * 255.0).astype(np.uint8)


def write_image(path, image: np.ndarray, metadata: dict | None = None, exposure: float = 0.0, layers: dict | None = None) -> None:
    """Writes `image` (H, W, 3) linear RGB. `.exr`: float32 with metadata and optional extra layers
    (name -> (H, W, 3)), written to a temp file and renamed so that a reader never sees half a
    file; `.png`/`.jpg`: a tone-mapped sRGB preview."""
    import OpenImageIO as oiio

    path = Path(path)
    ext = path.suffix.lower()
    img = np.ascontiguousarray(np.asarray(image, dtype=np.float32)[..., :3])
    h, w = img.shape[:2]
    if ext == ".exr":
        channels = [img]
        names = ["R", "G", "B"]
        for lname, layer in (layers or {}).items():
            channels.append(np.asarray(layer, np.float32)[..., :3])
            names += [f"{lname}.R", f"{lname}.G", f"{lname}.B"]
        data = np.ascontiguousarray(np.concatenate(channels, axis=2))
        spec = oiio.ImageSpec(w, h, data.shape[2], "float")
        spec.channelnames = tuple(names)
        spec.attribute("compression", "zip")
        for k, v in (metadata or {}).items():
            spec.attribute(f"causticl:{k}", str(v))
        pixels = data
    elif ext in (".png", ".jpg", ".jpeg"):
        spec = oiio.ImageSpec(w, h, 3, "uint8")
        pixels = tonemap(img, exposure)
    else:
        raise InputError(f"-o {path}: unsupported image format '{ext}' (use .exr or .png)")
    folder = path.parent if str(path.parent) else Path(".")
    folder.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{path.stem}-", suffix=ext)
    os.close(fd)
    out = oiio.ImageOutput.create(tmp)
    if out is None or not out.open(tmp, spec):
        os.unlink(tmp)
        raise InputError(f"cannot write image {path}: {oiio.geterror()}")
    try:
        ok = out.write_image(pixels)
        out.close()
        if not ok:
            raise InputError(f"cannot write image {path}: {oiio.geterror()}")
        os.chmod(tmp, new_file_mode())
        os.replace(tmp, path)
    except BaseException:  # a failed rename (path is a folder), Ctrl-C: no temp file is left
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def read_image(path, layer: str | None = None) -> np.ndarray:
    """Reads an image as float32 (H, W, 3): the RGB channels, or those of `layer`."""
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise InputError(f"cannot read image {path}: {oiio.geterror() or 'no such file'}")
    spec = inp.spec()
    data = inp.read_image(0, 0, 0, spec.nchannels, "float")
    names = list(spec.channelnames)
    inp.close()
    if data is None:
        raise InputError(f"cannot read image {path}")
    data = np.asarray(data, dtype=np.float32).reshape(spec.height, spec.width, spec.nchannels)
    prefix = f"{layer}." if layer else ""
    try:
        idx = [names.index(prefix + c) for c in "RGB"]
    except ValueError:
        if layer:
            raise InputError(f"image {path} has no layer '{layer}'") from None
        idx = [0, 1, 2] if spec.nchannels >= 3 else [0, 0, 0]
    return np.ascontiguousarray(data[..., idx])


def read_metadata(path) -> dict:
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise InputError(f"cannot read image {path}")
    spec = inp.spec()
    out = {a.name.split(":", 1)[1]: a.value for a in spec.extra_attribs if a.name.startswith("causticl:")}
    inp.close()
    return out


def json_default(o):
    """numpy values in JSON: integers, floats and arrays as such, anything else as its str."""
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)
