"""The files a render writes, checked before it starts and saved after it ends.

Before: every output (image, caustics layer, stats, checkpoint) must be writable: a known image
format, not a folder, in a folder that exists or can be made and takes a new file; a render is
not started to find out afterwards. After: a write that still fails (the disk filled up, the
folder was removed) saves the image under a fallback name in the working directory and says
where, so that the render is never lost.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from causticl.errors import InputError
from causticl.imageio import IMAGE_SUFFIXES, write_image


def check_writable(path, what: str) -> Path:
    """Refuses, with one line, an output path that cannot take a file."""
    p = Path(path)
    if p.is_dir():
        raise InputError(f"{what} {p}: is a folder, expected a file name")
    folder = p.parent if str(p.parent) else Path(".")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=folder, prefix=".causticl-probe-")
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise InputError(f"{what} {p}: cannot write in the folder {folder} ({e.strerror or e})") from None
    return p


def check_image_output(path, what: str = "-o") -> Path:
    p = Path(path)
    if p.suffix.lower() not in IMAGE_SUFFIXES:
        raise InputError(f"{what} {p}: unsupported image format '{p.suffix}' (use .exr or .png)")
    return check_writable(p, what)


def fallback_path(out: Path) -> Path:
    """A free name in the working directory for an image that could not be written at `out`."""
    stem = out.stem or "render"
    for i in range(1000):
        cand = Path.cwd() / f"{stem}.causticl-saved{'' if i == 0 else f'-{i}'}.exr"
        if not cand.exists():
            return cand
    return Path.cwd() / f"{stem}.causticl-saved-{os.getpid()}.exr"


def save_image(out: Path, image, *, metadata: dict, exposure: float, layers, log) -> bool:
    """Writes the image; if that fails, saves it (EXR, with its layers) under fallback_path and
    says where. True when `out` was written."""
    try:
        write_image(out, image, metadata=metadata, exposure=exposure, layers=layers if out.suffix.lower() == ".exr" else None)
        return True
    except (InputError, OSError) as e:
        log(f"causticl: error: cannot write image {out}: {getattr(e, 'strerror', None) or e}")
    rescue = fallback_path(out)
    try:
        write_image(rescue, image, metadata=metadata, layers=layers)
        log(f"causticl: the image is saved as {rescue} instead")
    except (InputError, OSError) as e:
        log(f"causticl: error: the image is lost: cannot write {rescue} either ({getattr(e, 'strerror', None) or e})")
    return False
