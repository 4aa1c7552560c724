"""Inline math of kernels/common/math.h that stands in for a builtin, against float64 numpy."""

from __future__ import annotations

import numpy as np
import pytest
from kernel_harness import build, run

pytestmark = pytest.mark.filterwarnings("ignore::pyopencl.RepeatedKernelRetrieval")

SRC = """
#include "common/math.h"
__kernel void atan2_poly_test(__global const float2* yx, __global float* out, int n) {
    int i = get_global_id(0);
    if (i >= n) return;
    out[i] = m_atan2_poly(yx[i].x, yx[i].y);
}
"""
# m_atan2_poly's stated bounds (math.h), over every quadrant and ratios of 1e-9..1e9
ATAN2_RTOL, ATAN2_ATOL = 2.1e-7, 2.8e-7


def test_atan2_poly_matches_float64(cl_env):
    rng = np.random.default_rng(7)
    n = 200000
    yx = (rng.standard_normal((n, 2)) * np.exp(rng.uniform(-10.0, 10.0, (n, 2)))).astype(np.float32)
    # the axes, the diagonals and zero
    special = np.array([[0, 1], [0, -1], [1, 0], [-1, 0], [1, 1], [-1, -1], [1, -1], [0, 0], [1e-30, 1], [3, 1e-30]], np.float32)
    yx = np.concatenate([yx, special])
    out = np.zeros(len(yx), np.float32)
    run(cl_env, build(cl_env, SRC, name="tests/atan2_poly_test.cl"), "atan2_poly_test", len(yx), yx, out, np.int32(len(yx)))
    y, x = yx[:, 0].astype(np.float64), yx[:, 1].astype(np.float64)
    ref = np.arctan2(y, x)
    err = np.abs(out - ref)
    assert err.max() <= ATAN2_ATOL, (err.max(), yx[np.argmax(err)])
    rel = err / np.where(ref != 0.0, np.abs(ref), 1.0)
    assert rel.max() <= ATAN2_RTOL, (rel.max(), yx[np.argmax(rel)])
