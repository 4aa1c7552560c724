"""Temporal reuse and sequences."""

import json

import numpy as np
import pytest
from conftest import REPO
from mitsuba_oracle import agreement

from causticl.commands import cli
from causticl.errors import InputError
from causticl.rendering.sequence import render_sequence, scene_at
from causticl.scene import load_scene
from causticl.scene.model import AnimationKey


def _ring(w=48, h=36):
    sc = load_scene(REPO / "scenes" / "gold-ring.xml", width=w, height=h)
    sc.reuse.phase1_spp, sc.reuse.size = 1, 2
    return sc


def _moving_light(sc, degrees=3.0):
    light = next(i for i, s in enumerate(sc.shapes) if s.emitter is not None)
    sc.animation = [AnimationKey(target=f"shape:{light}", kind="rotate", axis=np.array([0.0, 1.0, 0.0]), center=np.zeros(3), degrees_per_frame=degrees)]
    return sc


def test_scene_at_rotates_the_light():
    sc = _moving_light(_ring(), degrees=90.0)
    light = next(s for s in sc.shapes if s.emitter is not None)
    c0 = light.to_world[:3, 3]
    c1 = next(s for s in scene_at(sc, 1).shapes if s.emitter is not None).to_world[:3, 3]
    np.testing.assert_allclose(c1, [c0[2], c0[1], -c0[0]], atol=1e-9)  # 90 degrees about +y


@pytest.mark.slow
def test_static_scene_temporal_matches_spatial():
    """Same expected image with and without temporal reuse on a static scene, and at least as
    many solutions found with it (frames after the first)."""
    sc = _ring()
    frames = 4
    imgs = {}
    sols = {}
    for temporal in (False, True):
        out = []
        st = render_sequence(sc, frames, method="reuse", temporal=temporal, spp=8, progress=False, on_frame=lambda f, r: out.append(r.image.astype(np.float64)))
        imgs[temporal] = out[1:]
        sols[temporal] = sum(s["manifold"]["solutions"] for s in st[1:])
    a = agreement(imgs[True], imgs[False], block=8)
    assert a["max_abs_z"] < a["threshold"], a
    assert abs(a["mean_a"] - a["mean_b"]) < 4 * a["mean_se"] + 1e-4, a
    assert sols[True] >= sols[False]


# Slow: its own SMS program builds cold in CI (the default suite's 15-minute budget).
@pytest.mark.slow
def test_moving_light_every_record_is_solved_again():
    """With the light moving, the previous frame's records are only starting points: every start
    of frame k + 1 runs a fresh Newton solve (walks + seeds that missed = starts)."""
    sc = _moving_light(_ring(32, 24))
    sc.reuse.progressive = False  # no fresh trials: every walk starts from a record
    st = render_sequence(sc, 3, method="reuse", temporal=True, spp=2, progress=False)
    for s in st[1:]:
        m, r = s["manifold"], s["reuse"]
        starts = round(r["trials_mean"] * r["requests"])
        assert starts > 0
        assert m["walks"] + m["seed_failures"] == starts
        assert r["temporal"]


def test_device_memory_constant_over_a_long_sequence():
    sc = _moving_light(_ring(16, 12), degrees=2.0)
    st = render_sequence(sc, 51, method="reuse", temporal=True, spp=1, progress=False)
    assert st[50]["device_bytes"] == st[2]["device_bytes"]
    assert all(s["nonfinite_samples"] == 0 for s in st)


def test_sequence_cli_writes_frames_and_json_lines(tmp_path):
    pattern = str(tmp_path / "f_%03d.exr")
    stats = tmp_path / "s.jsonl"
    code = cli.main(["sequence", str(REPO / "scenes" / "gold-ring.xml"), "--frames", "2", "--method", "reuse", "--spp", "1",
                     "--width", "16", "--height", "12", "-o", pattern, "--stats", str(stats), "--quiet"])
    assert code == 0
    assert (tmp_path / "f_000.exr").exists() and (tmp_path / "f_001.exr").exists()
    lines = [json.loads(x) for x in stats.read_text().splitlines()]
    assert [x["frame"] for x in lines] == [0, 1]
    for k in ("scene", "method", "width", "height", "spp", "seed", "device", "time_s", "build_s", "cache_hit", "features", "device_bytes", "manifold", "reuse", "nonfinite_samples"):
        assert k in lines[1], k


def test_temporal_frames_run_phase1_at_their_own_rate():
    """reuse.temporal_phase1_spp lowers phase 1's rate once the previous frame's records are
    merged in: half the phase-1 walks of its own at 1 spp against 2 (the re-solved records of
    the previous frame come on top)."""
    sc = _moving_light(_ring(32, 24))
    sc.reuse.phase1_spp, sc.reuse.temporal_phase1_spp = 2, 1
    st = render_sequence(sc, 2, method="reuse", temporal=True, spp=1, progress=False)
    assert [s["reuse"]["phase1_spp"] for s in st] == [2, 1]
    fresh = [s["reuse"]["phase1"]["walks"] + s["reuse"]["phase1"]["seed_failures"] for s in st]
    previous = st[0]["reuse"]["stored_paths"]
    assert fresh[1] - previous <= 0.6 * fresh[0]
    sc.reuse.temporal_phase1_spp = 3
    with pytest.raises(InputError, match="reuse.temporal_phase1_spp"):
        render_sequence(sc, 1, method="reuse", temporal=True, spp=1, progress=False)
