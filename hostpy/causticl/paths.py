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
