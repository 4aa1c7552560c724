"""Rendering on a Dask cluster: a LocalCluster of 2 worker processes renders a still
bitwise equal to the one-device render, a sequence in chunks equal frame for frame to local runs
of the same chunks, and survives a worker killed in the middle of a task."""

import os
import signal
import sys
import threading
import time

import numpy as np
import pytest

from causticl.errors import InputError
from causticl.rendering import cluster, engine
from causticl.rendering.sequence import render_sequence
from causticl.scene import load_scene

try:
    import distributed
except ImportError:
    distributed = None

needs_dask = pytest.mark.skipif(distributed is None, reason='dask.distributed is not installed (pip install "causticl[cluster]")')


def _scene(name, w=32, h=24):
    return load_scene(name, width=w, height=h)


@pytest.fixture(scope="module")
def local_cluster():
    """Two worker processes, each with one thread and PoCL pinned to its share of the cores."""
    import logging

    lc = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0", env=cluster.worker_env(2), silence_logs=logging.ERROR)
    try:
        yield lc
    finally:
        lc.close()


def test_without_dask_the_error_names_the_extra(monkeypatch, capsys):
    from causticl.commands.cli import main

    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed -> ImportError
    with pytest.raises(InputError, match=r'--workers needs the cluster extra: pip install "causticl\[cluster\]"'):
        cluster.require_dask()
    assert main(["render", "ring", "--width", "8", "--height", "8", "--spp", "1", "--workers", "2", "-o", "unused.exr"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ['causticl: error: --workers needs the cluster extra: pip install "causticl[cluster]"']


def test_tile_sets_cover_the_frame_once_on_reuse_regions():
    sc = _scene("moving-light", 136, 72)  # reuse ranges of 4 pixels, regions of 32
    region = 32  # 8 ranges a side (REUSE_REGION_RANGES)
    assert sc.reuse.size == 4 and sc.reuse.region == region
    tiles = cluster.cluster_tiles(sc, 2)
    assert len(tiles) >= cluster.TASKS_PER_WORKER * 2
    owner = np.zeros((72, 136), int)
    for t in tiles:
        owner[t.y : t.y + t.h, t.x : t.x + t.w] += 1
        assert t.x % region == 0 and t.y % region == 0
    assert np.all(owner == 1)
    sets = cluster.tile_sets(tiles, 5)
    assert len(sets) == 5 and sum(sets, []) == tiles


@needs_dask
@pytest.mark.parametrize("method", ["pt", "sms", "reuse"])
def test_still_on_two_workers_is_bitwise_the_local_render(local_cluster, method):
    sc = _scene("ring")
    local = engine.render(sc, method=method, spp=4, device="cpu", progress=False)
    remote = cluster.render_cluster(sc, method=method, spp=4, device="cpu", progress=False, scheduler=local_cluster.scheduler_address, log=lambda m: None)
    assert np.array_equal(local.image, remote.image)
    assert np.array_equal(local.film.rgb, remote.film.rgb) and np.array_equal(local.film.count, remote.film.count)
    c = remote.stats["cluster"]
    assert c["workers"] == 2 and c["tasks"] >= 2 and c["retries"] == 0 and c["bytes_sent"] > 0
    assert remote.stats["spp"] == 4 and remote.stats["nonfinite_samples"] == local.stats["nonfinite_samples"]
    if method != "pt":
        assert remote.stats["manifold"] == local.stats["manifold"]


@needs_dask
def test_a_local_checkpoint_resumes_on_the_cluster(local_cluster, tmp_path):
    sc = _scene("ring")
    ckpt = tmp_path / "ring.ckpt.npz"
    engine.render(sc, method="pt", spp=2, device="cpu", progress=False, checkpoint=(ckpt, 0))
    full = engine.render(sc, method="pt", spp=4, device="cpu", progress=False)
    resumed = cluster.render_cluster(sc, method="pt", spp=4, device="cpu", progress=False, resume=ckpt, scheduler=local_cluster.scheduler_address, log=lambda m: None)
    assert resumed.stats["spp"] == 4 and np.array_equal(full.image, resumed.image)


def _local_frames(sc, start, n, **kw):
    out = {}
    render_sequence(sc, n, start=start, progress=False, on_frame=lambda f, r: out.__setitem__(f, r.image), **kw)
    return out


@pytest.mark.slow
@needs_dask
def test_sequence_in_chunks_equals_local_runs_of_the_chunks(local_cluster, tmp_path):
    from causticl.imageio import read_image

    sc = _scene("moving-light", 16, 12)
    kw = dict(method="reuse", temporal=True, spp=2, device="cpu", seed=3)
    pattern = str(tmp_path / "f_%02d.exr")
    out = cluster.render_sequence_cluster(sc, 6, pattern, chunk=3, scheduler=local_cluster.scheduler_address, progress=False, log=lambda m: None, **kw)
    local = {**_local_frames(sc, 0, 3, **kw), **_local_frames(sc, 3, 3, **kw)}
    assert [s["frame"] for s in out["frames"]] == list(range(6))
    for f in range(6):
        assert np.array_equal(read_image(pattern % f), local[f]), f"frame {f}"
    # A chunk's first frame starts spatial-only; the others merge the previous frame's records.
    firsts = [s["frame"] for s in out["frames"] if s["cluster"]["chunk_first"]]
    assert firsts == [0, 3]
    assert [s["reuse"]["phase1_spp"] for s in out["frames"]] == [sc.reuse.phase1_spp if f in (0, 3) else sc.reuse.temporal_phase1_spp for f in range(6)]
    c = out["cluster"]
    assert c["tasks"] == 2 and c["retries"] == 0 and c["bytes_sent"] > 0
    assert sorted(os.listdir(tmp_path)) == [f"f_{f:02d}.exr" for f in range(6)]


def _kill_a_worker_mid_chunk(lc, folder, killed: dict) -> None:
    """Waits until a chunk has written its first frame, then kills the worker process that is
    rendering a chunk (SIGKILL: no cleanup of any kind)."""
    client = distributed.Client(lc.scheduler_address)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            marks = [p for d in folder.glob(".causticl-job-*") for p in d.glob("*.json")]
            busy = [w for w, keys in client.processing().items() if keys]
            if marks and busy:
                pid = client.run(os.getpid, workers=[busy[0]])[busy[0]]
                killed["marked"] = {int(p.stem): os.stat(folder / f"f_{int(p.stem):02d}.exr").st_mtime_ns for p in marks}
                killed["time_ns"] = time.time_ns()
                os.kill(pid, signal.SIGKILL)
                killed["pid"] = pid
                return
            time.sleep(0.05)
    finally:
        client.close()


@needs_dask
def test_a_worker_killed_mid_task_and_every_frame_is_written_once(local_cluster, tmp_path):
    from causticl.imageio import read_image

    sc = _scene("moving-light", 16, 12)
    kw = dict(method="sms", spp=4, device="cpu", seed=5)
    pattern = str(tmp_path / "f_%02d.exr")
    killed: dict = {}
    killer = threading.Thread(target=_kill_a_worker_mid_chunk, args=(local_cluster, tmp_path, killed), daemon=True)
    killer.start()
    out = cluster.render_sequence_cluster(sc, 6, pattern, chunk=3, scheduler=local_cluster.scheduler_address, progress=False, log=lambda m: None, **kw)
    killer.join(timeout=5)
    assert "pid" in killed, "no worker was killed"
    assert out["cluster"]["retries"] >= 1 and not out["interrupted"]
    assert [s["frame"] for s in out["frames"]] == list(range(6))
    # Every frame once, whole, and no temporary file or job folder left behind.
    assert sorted(os.listdir(tmp_path)) == [f"f_{f:02d}.exr" for f in range(6)]
    for f in range(6):
        assert read_image(pattern % f).shape == (12, 16, 3)
    # Frames written before the kill were not written again by the chunk's second try.
    for f, mtime in killed["marked"].items():
        assert os.stat(pattern % f).st_mtime_ns == mtime
    local = _local_frames(sc, 0, 3, **kw)
    for f in range(3):
        assert np.array_equal(read_image(pattern % f), local[f])


@needs_dask
@pytest.mark.slow
def test_ctrl_c_cancels_the_tasks_and_keeps_the_finished_frames(tmp_path):
    """`causticl sequence --workers 2` and Ctrl-C (SIGINT to the whole process group, as a
    terminal sends it): exit 130, the frames written are whole and have their stats lines, no
    temporary file or job folder is left."""
    import json
    import subprocess

    from causticl.imageio import read_image

    pattern = str(tmp_path / "f_%02d.exr")
    cmd = [sys.executable, "-m", "causticl.commands.cli", "sequence", "moving-light", "--frames", "24", "--chunk", "3", "--workers", "2",
           "--width", "16", "--height", "12", "--spp", "4", "--method", "sms", "-o", pattern, "--stats", str(tmp_path / "s.jsonl"), "--quiet"]
    proc = subprocess.Popen(cmd, start_new_session=True, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 180
    while time.monotonic() < deadline and not list(tmp_path.glob("f_*.exr")) and proc.poll() is None:
        time.sleep(0.1)
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    frames = sorted(tmp_path.glob("f_*.exr"))
    assert 1 <= len(frames) < 24
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([p.name for p in frames] + ["s.jsonl"])
    for p in frames:
        assert read_image(p).shape == (12, 16, 3)
    lines = [json.loads(x) for x in (tmp_path / "s.jsonl").read_text().splitlines()]
    assert {f"f_{s['frame']:02d}.exr" for s in lines} == {p.name for p in frames}
