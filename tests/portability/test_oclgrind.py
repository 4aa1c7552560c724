"""Each method's kernels under Oclgrind, which checks every memory access of every work-item:
out-of-bounds and invalid reads and writes, reads of uninitialized memory, a read of a buffer
created WRITE_ONLY. It reports them on stderr and lets the render finish, so each render runs in
its own process and the test reads that process's stderr.

pt runs pt_pass; sms, sms-unbiased and mnee run pt_pass and sms_pass under their switches;
reuse runs pt_pass, reuse_record and reuse_pass; the BVH build's bvh_split_level runs on a small
random mesh (its tree checked against the one PoCL builds); the kernel-level entry points
(trace_rays, trace_rays_ext, hit_surface, manifold_solve, manifold_eval) run through a few of
their own tests with CAUSTICL_TEST_DEVICE=oclgrind (slow: minutes each under the simulator). Under the simulator a tiny render still takes
about a minute, and its uninitialized-value checker (OCLGRIND_UNINITIALIZED) triples that: the
default run checks pt with it and sms without (pt_pass and sms_pass), the rest is marked slow.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from platforms import skip_unless_present

REPO = Path(__file__).resolve().parents[2]
# Oclgrind's diagnostics, and its fatal errors (a kernel it cannot load).
REPORT = re.compile(r"invalid|uninitiali[sz]ed|error|oclgrind|out of bounds|data race", re.I)
SIZE = (8, 6)
# Seconds one simulated render may take before the test gives up on it: reuse's takes about 390 s
# on 2 idle cores, and more than 480 on a loaded machine.
TIMEOUT_S = 1200


def oclgrind_render(method: str, out: Path, uninitialized: bool) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(REPO / "hostpy") + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env["OCLGRIND_UNINITIALIZED"] = "1" if uninitialized else "0"
    cmd = [sys.executable, "-m", "causticl.commands.cli", "render", "ring", "--method", method, "--width", str(SIZE[0]), "--height", str(SIZE[1])]
    cmd += ["--spp", "1", "--device", "oclgrind", "--quiet", "-o", str(out)]
    return subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=TIMEOUT_S)


SLOW = pytest.mark.slow


@pytest.mark.parametrize(
    "method, uninitialized",
    [
        ("pt", True),
        ("sms", False),
        pytest.param("sms", True, marks=SLOW),
        pytest.param("sms-unbiased", True, marks=SLOW),
        pytest.param("mnee", True, marks=SLOW),
        pytest.param("reuse", True, marks=SLOW),
    ],
)
def test_kernels_clean_under_oclgrind(method, uninitialized, tmp_path):
    skip_unless_present("oclgrind")
    p = oclgrind_render(method, tmp_path / "out.exr", uninitialized)
    reports = [ln for ln in p.stderr.splitlines() if REPORT.search(ln)]
    assert p.returncode == 0, p.stderr[-2000:]
    assert not reports, "\n".join(reports[:20])
    assert (tmp_path / "out.exr").is_file()


# The BVH build picks the first real CPU device; this child builds its kernel on Oclgrind instead
# and prints whether the tree equals the one PoCL builds from the same triangles.
BVH_CHILD = """
import numpy as np
from causticl.opencl import program
from causticl.opencl.context import context_and_queue
from causticl.opencl.device import select_devices
from causticl.upload import bvh, bvh_binary
rng = np.random.default_rng(7)
c = rng.uniform(-1.0, 1.0, (300, 1, 3))
tris = (c + rng.normal(0.0, 0.05, (300, 3, 3))).astype(np.float32)
ref = bvh.build(tris)
dev = select_devices("oclgrind")[0]
ctx, queue = context_and_queue(dev)
built = program.build(ctx, dev, [bvh_binary._BUILD_KERNEL], {})
bvh_binary._BUILD_ENV.update(device=dev, ctx=ctx, queue=queue, kernel=built.kernel("bvh_split_level"))
sim = bvh.build(tris)
# Bytes, not values: empty child slots hold NaN boxes.
print("same tree:", ref.nodes.tobytes() == sim.nodes.tobytes() and np.array_equal(ref.tri_loc, sim.tri_loc))
"""


def test_bvh_build_clean_under_oclgrind():
    skip_unless_present("oclgrind")
    env = dict(os.environ, PYTHONPATH=str(REPO / "hostpy") + os.pathsep + os.environ.get("PYTHONPATH", ""), OCLGRIND_UNINITIALIZED="1")
    p = subprocess.run([sys.executable, "-c", BVH_CHILD], capture_output=True, text=True, env=env, timeout=TIMEOUT_S)
    reports = [ln for ln in p.stderr.splitlines() if REPORT.search(ln)]
    assert p.returncode == 0, p.stderr[-2000:]
    assert not reports, "\n".join(reports[:20])
    assert "same tree: True" in p.stdout, p.stdout


# One small kernel-level test per entry point those tests' helpers launch.
KERNEL_TESTS = [
    ("tests/kernels/test_traversal.py", "normals_and_positions or tmax_limits"),  # trace_rays_ext, hit_surface
    ("tests/kernels/test_traversal.py", "empty_scene_misses"),  # trace_rays
    ("tests/kernels/test_manifold_kernel.py", "constraint_plane_mirror or walk_plane_mirror_closed_form"),  # manifold_eval, manifold_solve
]


@SLOW
@pytest.mark.parametrize("path, select", KERNEL_TESTS, ids=[k for _, k in KERNEL_TESTS])
def test_kernel_entry_points_clean_under_oclgrind(path, select):
    skip_unless_present("oclgrind")
    env = dict(os.environ, CAUSTICL_TEST_DEVICE="oclgrind", OCLGRIND_UNINITIALIZED="1")
    cmd = [sys.executable, "-m", "pytest", "-q", "-s", "-p", "no:cacheprovider", str(REPO / path), "-k", select]
    p = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=2 * TIMEOUT_S, cwd=REPO)
    out = p.stdout + p.stderr
    reports = [ln for ln in out.splitlines() if REPORT.search(ln) and "passed" not in ln]
    assert p.returncode == 0, out[-2000:]
    assert not reports, "\n".join(reports[:20])
