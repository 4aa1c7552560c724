"""LoadContext: where a scene file is, how the files it refers to are resolved and checked, how
missing textures are handled; and the small helpers the format readers share."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from causticl.errors import InputError
from causticl.scene import model
from causticl.scene.limits import MAX_IMAGE_SIDE, MISSING_TEXTURE_GRAY, one_line


@dataclass
class LoadContext:
    """Per-file state while parsing: the file (for messages), the folder relative paths start
    from, the options that change how referenced files are treated, and collected warnings."""

    file: Path
    allow_outside_paths: bool = False
    missing_textures: str = "error"
    warnings: list[str] = field(default_factory=list)

    @property
    def base_dir(self) -> Path:
        return self.file.parent

    def where(self, line: int | None = None) -> str:
        return f"{self.file}:{line}" if line else str(self.file)

    def error(self, line: int | None, message: str) -> InputError:
        return InputError(one_line(f"{self.where(line)}: {message}"))

    def resolve(self, name: str, what: str, line: int | None) -> Path:
        """A file the scene refers to, relative to the scene's folder. Paths that leave the
        folder (absolute, or climbing out with ..) are refused unless allow_outside_paths: a
        scene file from elsewhere should not make the renderer read arbitrary files."""
        if not name:
            raise self.error(line, f"{what}: empty file name")
        p = Path(name).expanduser()
        full = Path(os.path.normpath(p if p.is_absolute() else self.base_dir / p))
        base = Path(os.path.normpath(self.base_dir.absolute()))
        if not self.allow_outside_paths:
            # The real paths, links resolved: a symlink inside the folder to a file outside it
            # leaves the folder as much as a path with .. does.
            try:
                Path(os.path.realpath(full)).relative_to(os.path.realpath(base))
            except ValueError:
                raise self.error(
                    line, f"{what} '{name}' lies outside the scene's folder {base} (allow it with --allow-outside-paths, or allow_outside_paths=True in the API)"
                ) from None
        return full

    def existing_file(self, name: str, what: str, line: int | None) -> Path:
        full = self.resolve(name, what, line)
        if not full.is_file():
            raise self.error(line, f"{what} '{name}' not found (looked for {full})")
        return full

    def image_file(self, name: str, what: str, line: int | None) -> Path:
        """An existing image file, its size within MAX_IMAGE_SIDE (see check_image)."""
        full = self.existing_file(name, what, line)
        self.check_image(full, name, what, line)
        return full

    def check_image(self, full: Path, name: str, what: str, line: int | None) -> None:
        """Refuses an image whose header claims more than MAX_IMAGE_SIDE pixels per side, before
        any pixel is read. A file without a readable header is left to the reader of its
        pixels, which reports it when the scene is rendered."""
        # OpenImageIO is a large native library: loaded only once a scene names an image.
        import OpenImageIO as oiio

        inp = oiio.ImageInput.open(str(full))
        if inp is None:
            oiio.geterror()  # clears OIIO's error state for the later reader
            return
        try:
            spec = inp.spec()
            w, h = int(spec.width), int(spec.height)
        finally:
            inp.close()
        if min(w, h) < 1 or max(w, h) > MAX_IMAGE_SIDE:
            raise self.error(line, f"{what} '{name}': {w}x{h} pixels, beyond the limit of {MAX_IMAGE_SIDE} pixels per side")

    def texture_file(self, name: str, what: str, line: int | None) -> Path | None:
        """Resolved path of a colour texture, or None when it is missing and missing textures
        are replaced by gray (with a warning)."""
        full = self.resolve(name, what, line)
        if full.is_file():
            self.check_image(full, name, what, line)
            return full
        if self.missing_textures == "gray":
            self.warnings.append(
                f"{self.where(line)}: {what} '{name}' not found: using constant gray {MISSING_TEXTURE_GRAY} (textures.missing=gray)"
            )
            return None
        raise self.error(line, f"{what} '{name}' not found (looked for {full}; load with textures.missing=gray to use gray)")


def role_flags(single: bool | None, multi: bool | None) -> tuple[bool | None, bool | None]:
    """The model's (role, multi) pair from a file's caustic_*_single / caustic_*_multi flags: the
    role (Shape.caster, Emitter.caustic) holds if either flag does, and `multi` is kept; both
    None when the file gives neither (then causticl.scene.infer decides)."""
    if single is None and multi is None:
        return None, None
    return bool(single) or bool(multi), multi


def gray_texture() -> model.Texture:
    return model.Texture(kind="constant", value=np.full(3, MISSING_TEXTURE_GRAY))
