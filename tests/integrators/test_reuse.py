"""The reuse method: records found at a low sample rate contain the solutions SMS finds
with many trials, ranges without records do no walk, and walks started from records need fewer
Newton iterations than SMS's."""

import manifold_ref as ref
import numpy as np
import pytest

from causticl import manifold
from causticl.rendering.engine import open_session, render
from causticl.scene import load_scene

W, H = 36, 27


@pytest.fixture(scope="module")
def ring_scene():
    return load_scene("ring", width=W, height=H)  # the built-in copy of ring.xml


def _record_fields(records):
    bits = records[:, 3].view(np.uint32)
    return bits & 0xFFFF, (bits >> 16) & 0xFF  # shape, depth


def _camera_floor_points(scene):
    """Pixel-centre primary rays of the ring scene hitting the floor (y = 0) directly, in
    float64 numpy: the shading points phase 1 anchors its records at."""
    from causticl.upload.scenegpu import _camera_array

    cam = _camera_array(scene)[0]
    o, f, r, u = (cam[k][:3].astype(np.float64) for k in ("origin", "forward", "right", "up"))
    ys, xs = np.mgrid[0:H, 0:W]
    fx = (xs + 0.5) / W * 2 - 1
    fy = 1 - (ys + 0.5) / H * 2
    d = f + fx[..., None] * r + fy[..., None] * u
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    t = -o[1] / d[..., 1]
    p = o + t[..., None] * d
    ring = ref.Cylinder.from_to_world(next(s for s in scene.shapes if s.kind == "cylinder").to_world, None)
    t_ring = ring.intersect(np.broadcast_to(o, d.shape).reshape(-1, 3), d.reshape(-1, 3)).reshape(H, W)
    visible = (t > 0) & (t < t_ring)
    return p, visible


def test_reuse_records_contain_sms_solutions(ring_scene):
    sc = ring_scene
    sc.reuse.phase1_spp, sc.reuse.size, sc.reuse.trials = 2, 2, 16
    sess = open_session(sc, "reuse")
    integ = sess.integrator
    integ.record_phase(seed=7)
    recs = integ.host_records
    shape, depth = _record_fields(recs)
    assert len(recs) > 50 and np.all(shape == next(i for i, s in enumerate(sc.shapes) if s.kind == "cylinder"))
    offsets, counts = integ.host_offsets, integ.host_counts
    points, visible = _camera_floor_points(sc)
    light = next(s for s in sc.shapes if s.emitter is not None)
    xl = light.to_world[:3, 3]
    rng = np.random.default_rng(5)
    caster = next(i for i, s in enumerate(sc.shapes) if s.kind == "cylinder")
    checked = contained = 0
    for py in range(0, H, 3):
        for px in range(0, W, 3):
            if not visible[py, px]:
                continue
            bx, by = px // 2 * 2, py // 2 * 2
            block = [q for q in (by * W + bx, by * W + bx + 1, (by + 1) * W + bx, (by + 1) * W + bx + 1) if q < W * H]
            # The records phase 2 gathers for a request at depth 0 (the floor seen directly).
            starts = np.concatenate([recs[offsets[q] : offsets[q] + counts[q]][depth[offsets[q] : offsets[q] + counts[q]] == 0, :3] for q in block])
            x0 = points[py, px]
            m = 256
            full = manifold.solve(sc, np.tile(x0, (m, 1)), np.tile(xl, (m, 1)), rng.random((m, 2)), caster=caster)
            sol_b = full["vertices"][full["converged"], 0]
            if len(sol_b) == 0:
                continue
            checked += 1
            if len(starts) == 0:
                continue
            part = manifold.solve(sc, np.tile(x0, (len(starts), 1)), np.tile(xl, (len(starts), 1)), starts[:, None, :], caster=caster)
            sol_a = part["vertices"][part["converged"], 0]
            if len(sol_a) == 0:
                continue
            db = (sol_b - x0) / np.linalg.norm(sol_b - x0, axis=1, keepdims=True)
            da = (sol_a - x0) / np.linalg.norm(sol_a - x0, axis=1, keepdims=True)
            same = np.abs(db @ da.T - 1.0) < 1e-4
            contained += bool(np.all(same.any(axis=1)))
    assert checked >= 8
    assert contained >= 0.95 * checked, (contained, checked)


def test_reuse_walks_only_where_records_are():
    sc = load_scene("ring", width=W, height=H, **{"reuse.progressive": False})
    r = render(sc, method="reuse", spp=2, progress=False)
    m, ru = r.stats["manifold"], r.stats["reuse"]
    # Without progressive records every phase-2 walk started from a gathered record: walks +
    # seeds that missed the caster equal the starts, and requests whose range had no record
    # started nothing.
    starts = round(ru["trials_mean"] * ru["requests"])
    assert m["walks"] + m["seed_failures"] == starts
    assert m["explore_walks"] == 0 and ru["records_fresh"] == 0
    assert 0 < ru["requests_without_records"] < ru["requests"]
    assert r.stats["nonfinite_samples"] == 0


def test_progressive_reuse_explores_once_per_request_and_caster(ring_scene):
    r = render(ring_scene, method="reuse", spp=2, progress=False)
    m, ru = r.stats["manifold"], r.stats["reuse"]
    # One caster, one fresh trial per request: the fresh walks (and the seeds of them that
    # missed it) are at most the requests; the rest of the walks started from records.
    assert 0 < m["explore_walks"] <= ru["requests"]
    starts = round(ru["trials_mean"] * ru["requests"])
    assert m["walks"] - m["explore_walks"] <= starts
    assert ru["progressive"] and ru["records_fresh"] > 0
    assert r.stats["nonfinite_samples"] == 0


def test_reuse_needs_fewer_iterations_than_sms(ring_scene):
    sms = render(ring_scene, method="sms", spp=2, progress=False).stats["manifold"]
    reuse = render(ring_scene, method="reuse", spp=2, progress=False).stats["manifold"]
    assert reuse["newton_iterations_mean_recorded"] < sms["newton_iterations_mean_stage2"]
    # Also without the walks stopped early on a solution already found.
    assert reuse["stopped_as_duplicate"] > 0
    assert reuse["newton_iterations_mean_completed"] < sms["newton_iterations_mean_stage2"]
    assert reuse["successes"] / reuse["walks"] > sms["successes"] / sms["walks"]


def test_reuse_storage_is_reported_and_small(ring_scene):
    r = render(ring_scene, method="reuse", spp=1, progress=False)
    ru = r.stats["reuse"]
    assert ru["storage_bytes"] == 16 * max(ru["stored_paths"], 1) + 8 * W * H
    # Per pixel the pool holds a few records: at 1920x1080 this stays far below 200 MB.
    per_pixel = ru["storage_bytes"] / (W * H)
    assert per_pixel * 1920 * 1080 < 200e6



def test_phase1_makes_reuse_trials_per_caster():
    # reuse.trials is phase 1's M, whatever sms.trials says: each request of phase 1 starts M
    # walks on the one caster (walks + seeds that missed it), so with the same requests (same
    # seed) 6 trials start exactly 3 times the walks of 2.
    from causticl.integrators.sms import STAT

    started = {}
    for trials in (2, 6):
        sc = load_scene("ring", width=16, height=12, **{"reuse.trials": trials, "sms.trials": 11, "reuse.phase1_spp": 1})
        sess = open_session(sc, "reuse")
        sess.integrator.record_phase(seed=3)
        p1 = sess.integrator.phase1_totals
        started[trials] = p1[STAT["walks"]] + p1[STAT["seed_failures"]]
    assert started[2] > 0 and started[6] == 3 * started[2]
