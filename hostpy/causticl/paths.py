"""Where the package's data folders are: inside the package in a wheel, beside it in a checkout."""

from __future__ import annotations

from pathlib import Path


def package_data_dir(name: str) -> Path:
    """`kernels` or `scenes`: inside the package in a wheel (`causticl/<name>`), else the checkout's."""
    here = Path(__file__).resolve().parent
    for cand in (here / name, here.parent.parent / name):
        if cand.is_dir():
            return cand
    raise FileNotFoundError(f"causticl installation is missing its '{name}' folder")


def new_file_mode() -> int:
    """The mode a newly created file gets under the process's umask (0o666 & ~umask): outputs
    are written to a temp file first (which mkstemp makes 0600), then given this mode."""
    import os

    mask = os.umask(0o022)
    os.umask(mask)
    return 0o666 & ~mask
