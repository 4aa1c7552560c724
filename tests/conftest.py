import os
import sys
from pathlib import Path

import numpy as np
import pytest

# Tests build many small programs; keep PoCL's cache in one place the suite reuses.
os.environ.setdefault("CAUSTICL_CACHE_DIR", str(Path(__file__).resolve().parent.parent / ".cache" / "causticl"))
# Before any test module imports pyopencl: causticl names the pip-installed runtimes to the ICD
# loader, which reads that list once, when pyopencl starts it.
import causticl  # noqa: E402,F401

REPO = Path(__file__).resolve().parent.parent
# Helpers shared by the test folders (kernel harness, float64 references, the Mitsuba oracle).
sys.path.insert(0, str(REPO / "tests" / "support"))
# The SMS authors' public scene files and normal maps (their repository's results/ scenes), which
# this repository does not redistribute: tests that import them run where CAUSTICL_REFERENCE_SCENES
# names their folder, and are skipped, with the reason, elsewhere.
_REFERENCE_SCENES_ENV = os.environ.get("CAUSTICL_REFERENCE_SCENES", "")
REFERENCE_SCENES = Path(_REFERENCE_SCENES_ENV) if _REFERENCE_SCENES_ENV else None
needs_reference_scenes = pytest.mark.skipif(
    REFERENCE_SCENES is None or not (REFERENCE_SCENES / "ring.xml").is_file(),
    reason=f"the SMS reference scenes are not at {REFERENCE_SCENES or '(unset)'} (set CAUSTICL_REFERENCE_SCENES to their folder)",
)


@pytest.fixture(scope="session")
def cl_device():
    from causticl.opencl.device import select_devices

    # CAUSTICL_TEST_DEVICE runs the kernel-level tests on another platform (`intel`, `gpu`).
    return select_devices(os.environ.get("CAUSTICL_TEST_DEVICE", "cpu"))[0]


@pytest.fixture(scope="session")
def cl_env(cl_device):
    from causticl.opencl.context import context_and_queue

    ctx, queue = context_and_queue(cl_device)
    return cl_device, ctx, queue


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
