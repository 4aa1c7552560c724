"""The numbers the host and the kernels both use, read back from the kernels themselves.

The kernel headers are the natural home of these numbers (the kernels size arrays and index
counters with them); the host keeps its own copies to size buffers and name statistics. A probe
kernel, compiled into the real reuse program (so with its includes and switches), writes the
kernel's values, and each is compared with the host's.
"""

import manifold_ref
import numpy as np
import pytest
from kernel_harness import run

from causticl.integrators import reuse, sms
from causticl.opencl import program
from causticl.scene import load_scene
from causticl.scene.limits import MAX_REUSE_RECORDS
from causticl.upload import scenegpu
from causticl.upload.features import derive_features

# The C name of each SMS_STAT_* counter the host reads, by its key in sms.STAT.
STAT_MACROS = {key: f"SMS_STAT_{key.upper()}" for key in sms.STAT}
# kernels/manifold/walk_impl.h's failure codes, by the host's name of each cause.
WALK_MACROS = {
    "success": "WALK_OK",
    "missed": "WALK_MISSED",
    "singular": "WALK_SINGULAR",
    "tir": "WALK_TIR",
    "no_progress": "WALK_NO_PROGRESS",
    "budget": "WALK_BUDGET",
    "wrong_event": "WALK_WRONG_EVENT",
    "degenerate": "WALK_DEGENERATE",
    "occluded": "WALK_OCCLUDED",
    "other_shape": "WALK_OTHER_SHAPE",
}


def host_constants() -> dict[str, int]:
    """C expression -> the host's value of it."""
    out = {
        "SMS_REQUESTS_PER_SAMPLE": sms.SMS_REQUESTS_PER_SAMPLE,
        "SMS_STATS_N": sms.SMS_STATS_N,
        "SMS_STAT_FAILURE0": sms.FAILURE0,
        "WALK_NUM_CAUSES": len(sms.CAUSES),
        "REUSE_SCRATCH": reuse.REUSE_SCRATCH,
        # A request's starts hold all of its pixel's records beside its range's.
        "REUSE_MAX_STARTS - REUSE_RANGE_STARTS": MAX_REUSE_RECORDS,
        "(int)sizeof(float4)": reuse.RECORD_BYTES,  # a record is a float4 (kernels/passes/reuse.cl)
    }
    out.update({STAT_MACROS[k]: v for k, v in sms.STAT.items()})
    out.update({WALK_MACROS[c]: code for code, c in enumerate(sms.CAUSES)})
    return out


def probe_source(exprs: list[str]) -> str:
    lines = [f"    out[{i}] = {e};" for i, e in enumerate(exprs)]
    body = "\n".join(lines)
    # The salt of the temporal streams must differ from the host's phase-1 salt (reuse.cl says why).
    return (
        "__kernel void constants_probe(__global int* out) {\n"
        "    if (get_global_id(0) != 0) return;\n"
        f"{body}\n"
        f"    out[{len(exprs)}] = (int)TEMPORAL_RNG_SALT;\n"
        "}\n"
    )


def kernel_values(cl_env, exprs: list[str]) -> np.ndarray:
    device, ctx, _ = cl_env
    scene = load_scene("ring", width=8, height=8)
    features = derive_features(scene, "reuse")
    assert features.has("REUSE")
    entries = reuse.ReuseIntegrator.entries + [("constants_probe.cl", probe_source(exprs))]
    built = program.build(ctx, device, entries, features.defines, generated={"generated/scene_args.h": scenegpu.scene_args_header(features)})
    out = np.full(len(exprs) + 1, -1, np.int32)
    run(cl_env, built, "constants_probe", 1, out)
    return out


def test_host_constants_match_the_kernels(cl_env):
    host = host_constants()
    exprs = sorted(host)
    out = kernel_values(cl_env, exprs)
    wrong = [f"{e}: kernel {int(v)}, host {host[e]}" for e, v in zip(exprs, out) if int(v) != host[e]]
    assert wrong == [], "host and kernel disagree: " + "; ".join(wrong)
    assert np.uint32(out[-1].view(np.uint32)) != np.uint32(reuse.PHASE1_SEED_SALT)


def test_every_counter_has_a_name():
    # The counters the host names, the failure block and SMS_STATS_N tile 0..SMS_STATS_N-1.
    failures = set(range(sms.FAILURE0 + 1, sms.FAILURE0 + len(sms.CAUSES)))
    named = set(sms.STAT.values())
    assert named.isdisjoint(failures)
    # FAILURE0 + 0 (success) is never counted: successes have their own counter.
    assert named | failures | {sms.FAILURE0} == set(range(sms.SMS_STATS_N))


def test_float_slots_are_the_weight_sums():
    # The two slots the kernel writes as float bits (tally_stats) and the host sums as floats;
    # their kernel values are checked with the others by SMS_STAT_WEIGHT_FULL / _REMOVED.
    assert sms.FLOAT_STATS == [sms.STAT["weight_full"], sms.STAT["weight_removed"]]
    block = np.zeros((3, sms.SMS_STATS_N), np.int32)
    block[:, sms.STAT["clamped"]] = 2
    block.view(np.float32)[:, sms.FLOAT_STATS] = [[1.5, 0.25]] * 3
    t = sms.sum_stats(block)
    assert t[sms.STAT["clamped"]] == 6 and list(t[sms.FLOAT_STATS]) == [4.5, 0.75]
    assert sms.manifold_stats(t)["clamped_weight_fraction"] == pytest.approx(0.75 / 4.5)


def test_reference_walk_uses_the_kernels_failure_codes():
    # tests/support/manifold_ref.py uses no causticl code; its codes are the kernel's by hand.
    ref = {"success": "SUCCESS", "missed": "MISSED_REPROJECTION", "singular": "SINGULAR", "tir": "TIR", "no_progress": "NO_PROGRESS", "budget": "BUDGET", "wrong_event": "WRONG_EVENT", "degenerate": "DEGENERATE_SEGMENT"}
    for cause, name in ref.items():
        assert getattr(manifold_ref, name) == sms.CAUSES.index(cause), name
