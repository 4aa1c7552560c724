"""Image files for the tests: environment maps in any suffix causticl's readers and Mitsuba 3 both
take, and 8-bit height maps for bump mapping."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from causticl.imageio import write_image


def write_map(path, data: np.ndarray) -> Path:
    """Writes (H, W, 3) linear values: EXR and PNG through causticl.imageio, RGBE `.hdr` (which
    causticl only reads) through OpenImageIO."""
    path = Path(path)
    data = np.ascontiguousarray(data, dtype=np.float32)
    if path.suffix.lower() != ".hdr":
        write_image(path, data)
        return path
    import OpenImageIO as oiio

    out = oiio.ImageOutput.create(str(path))
    if out is None or not out.open(str(path), oiio.ImageSpec(data.shape[1], data.shape[0], 3, "float")):
        raise OSError(f"cannot write {path}: {oiio.geterror()}")
    out.write_image(data)
    out.close()
    return path


def write_height_map(path, size: int, seed: int) -> Path:
    """A size x size 8-bit gray height field of independent texels: the tilt changes at every
    texel edge, which is where a wrong gradient would show."""
    import OpenImageIO as oiio

    path = Path(path)
    img = (np.random.default_rng(seed).random((size, size)) * 255).round().astype(np.uint8)[..., None]
    out = oiio.ImageOutput.create(str(path))
    out.open(str(path), oiio.ImageSpec(size, size, 1, "uint8"))
    out.write_image(img)
    out.close()
    return path
