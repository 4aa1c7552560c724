"""OpenCL runtimes installed as Python packages, made visible to the ICD loader.

PyOpenCL's wheel ships its own ICD loader (ocl-icd), which finds the runtimes whose `.icd` files
sit in its package folder: PoCL's and Oclgrind's wheels put theirs there. Intel's CPU runtime
wheel (`intel-opencl-rt`) instead installs `libintelocl.so` into `<sys.prefix>/lib` and an `.icd`
file naming a build-machine path that does not exist here, so the loader never finds it. ocl-icd
also loads the libraries listed in OCL_ICD_FILENAMES, in addition to its vendor files; naming
the packaged runtime there before PyOpenCL starts the loader is enough (the library finds its
own dependencies beside it through its RUNPATH). This module must not import pyopencl.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

ICD_FILES_ENV = "OCL_ICD_FILENAMES"
# Set to 0 to keep the loader's own view (the runtimes it finds without causticl's help).
AUTO_ENV = "CAUSTICL_PACKAGED_ICDS"
# Runtime libraries that pip wheels install under <prefix>/lib, by the platform they provide.
PACKAGED_RUNTIMES = {"Intel(R) OpenCL": "libintelocl.so"}


def _prefixes() -> list[Path]:
    """Where pip installs wheels' data files: this environment, and the base one below a venv."""
    out = []
    for p in (sys.prefix, sys.base_prefix):
        if p and Path(p) not in out:
            out.append(Path(p))
    return out


def packaged_runtimes() -> list[Path]:
    """The packaged runtime libraries present, in PACKAGED_RUNTIMES order, one per platform."""
    found = []
    for lib in PACKAGED_RUNTIMES.values():
        for prefix in _prefixes():
            path = prefix / "lib" / lib
            if path.is_file():
                found.append(path)
                break
    return found


def configure_icd_loader(environ=os.environ) -> list[str]:
    """Adds the packaged runtimes to OCL_ICD_FILENAMES (the user's entries kept first). Must run
    before PyOpenCL is imported: the loader reads the variable once. Returns what it added."""
    if environ.get(AUTO_ENV, "1") == "0" or "pyopencl._cl" in sys.modules:
        return []
    listed = [p for p in environ.get(ICD_FILES_ENV, "").split(os.pathsep) if p]
    listed_names = {Path(p).name for p in listed}
    added = [str(p) for p in packaged_runtimes() if p.name not in listed_names]
    if added:
        environ[ICD_FILES_ENV] = os.pathsep.join(listed + added)
    return added
