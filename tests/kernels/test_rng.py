"""Forked random streams (kernels/common/rng.h, rng_fork): a sample's later camera paths draw
streams forked from its first with consecutive salts; those of different seeds, salts and parents
must all be different streams, or renders with different seeds share paths (and their errors,
pooled over seeds, stop being independent)."""

from __future__ import annotations

import re

import numpy as np
import pytest
from kernel_harness import build, run

from causticl.paths import package_data_dir

pytestmark = pytest.mark.filterwarnings("ignore::pyopencl.RepeatedKernelRetrieval")

SRC = """
#include "common/rng.h"
__kernel void fork_test(__global uint4* out, int parents, int salts, int seeds, uint base) {
    int i = get_global_id(0);
    if (i >= parents * salts * seeds) return;
    int p = i % parents, k = (i / parents) % salts, s = i / (parents * salts);
    // distinct parents: spread pixel indices, a few sample indices
    Rng parent = rng_make((uint)(p * 7919), (uint)(p % 5), (uint)s);
    Rng child = rng_fork(&parent, base + (uint)k);
    out[i] = (uint4)(child.stream, child.sample, child.seed, child.dim);
}
"""
PARENTS, SALTS, SEEDS = 64, 64, 16


def children(cl_env, base: int) -> np.ndarray:
    n = PARENTS * SALTS * SEEDS
    out = np.zeros((n, 4), np.uint32)
    built = build(cl_env, SRC, name="tests/rng_fork_test.cl")
    run(cl_env, built, "fork_test", n, out, np.int32(PARENTS), np.int32(SALTS), np.int32(SEEDS), np.uint32(base))
    return out


def pt_path_salt() -> int:
    text = (package_data_dir("kernels") / "integrator" / "path.h").read_text()
    return int(re.search(r"#define\s+PT_PATH_SALT\s+(0x[0-9a-fA-F]+)u", text).group(1), 16)


@pytest.mark.parametrize("base", ["pt_path_salt", 0, 1])
def test_forked_streams_of_seeds_and_salts_are_all_different(cl_env, base):
    out = children(cl_env, pt_path_salt() if base == "pt_path_salt" else base)
    assert (out[:, 3] == 0).all()  # a child starts at its first dimension
    # (stream, sample, seed) name a stream: 65536 children, 96 random bits each
    assert len(np.unique(out[:, :3], axis=0)) == len(out)
