"""`causticl render`'s options and outputs: outputs checked before
rendering, a failed write saved under a fallback name, exit 130 after an interruption whatever
else fails, the umask honoured, --resume refusing another scene, the cache safe against a
concurrent `cache clear`, sizes and device lists that name nothing refused."""

from __future__ import annotations

import os
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO

import causticl
from causticl.commands import cli, common, outputs
from causticl.imageio import read_image, read_metadata
from causticl.rendering import engine
from causticl.rendering.checkpoint import checkpoint_path

SCENE_TOML = (
    '[camera]\norigin = [0, 1, 4]\ntarget = [0, 0, 0]\n[film]\nwidth = 8\nheight = 6\n'
    '[[emitters]]\nkind = "point"\nposition = [0, 3, 3]\nintensity = 10\n'
    '[[shapes]]\nkind = "sphere"\n'
)
TINY = ["--spp", "1", "--width", "8", "--height", "6", "--quiet"]


def run_cli(*args, cwd=None, env=None, timeout=600) -> subprocess.CompletedProcess:
    env = {**os.environ, **(env or {}), "PYTHONPATH": str(REPO / "hostpy")}
    return subprocess.run([sys.executable, "-m", "causticl.commands.cli", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, env=env, timeout=timeout)


def one_error_line(proc, *needles, code=2):
    assert proc.returncode == code, (proc.returncode, proc.stderr)
    errors = [ln for ln in proc.stderr.splitlines() if ln.startswith("causticl: error:")]
    assert len(errors) == 1 and "Traceback" not in proc.stderr, proc.stderr
    for n in needles:
        assert n in errors[0], (n, errors[0])
    return errors[0]


# ---------------------------------------------------------------------------------------------
# outputs checked before rendering (items 4, 5)


def test_bad_outputs_are_refused_before_anything_is_built(tmp_path):
    """Each refused in a fresh cache folder that stays empty: no kernel was built, nothing rendered."""
    (tmp_path / "a.exr").write_text("a file, not a folder")
    (tmp_path / "folder.exr").mkdir()
    cache_dir = tmp_path / "cache"
    env = {"CAUSTICL_CACHE_DIR": str(cache_dir)}
    cases = [
        (["-o", tmp_path / "x.tiff"], ["x.tiff", "unsupported image format '.tiff'"]),
        (["-o", tmp_path / "a.exr" / "x.exr"], ["a.exr/x.exr", "cannot write in the folder"]),
        (["-o", "/proc/x.exr"], ["/proc/x.exr", "cannot write in the folder"]),
        (["-o", tmp_path / "folder.exr"], ["folder.exr", "is a folder"]),
        (["-o", tmp_path / "ok.exr", "--stats", tmp_path], ["--stats", "is a folder"]),
    ]
    for opts, needles in cases:
        one_error_line(run_cli("render", "box", *TINY, *opts, env=env), *needles)
    assert not (cache_dir / "programs").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.exr", "folder.exr"]  # no cache folder either: nothing was built


def test_a_failed_write_saves_the_image_under_a_fallback_name(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    real = outputs.write_image
    target = tmp_path / "out" / "r.exr"

    def failing(path, *a, **kw):
        if Path(path) == target:
            raise OSError(28, "No space left on device")
        return real(path, *a, **kw)

    monkeypatch.setattr(outputs, "write_image", failing)
    assert cli.main(["render", "box", *TINY, "-o", str(target)]) == 2
    err = capsys.readouterr().err
    saved = tmp_path / "r.causticl-saved.exr"
    assert f"cannot write image {target}: No space left on device" in err and f"saved as {saved}" in err
    assert read_image(saved).shape == (6, 8, 3) and not target.exists()


def test_after_an_interruption_the_status_is_130_whatever_else_fails(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    render = engine.render

    def interrupted(*a, **kw):
        result = render(*a, **kw)
        result.interrupted = True
        return result

    def broken(*a, **kw):
        raise RuntimeError("the disk went away")

    monkeypatch.setattr(engine, "render", interrupted)
    monkeypatch.setattr(outputs, "write_image", broken)
    assert cli.main(["render", "box", "--spp", "1", "--width", "8", "--height", "6", "-o", str(tmp_path / "r.exr")]) == 130
    err = capsys.readouterr().err
    assert "interrupted" in err.splitlines()[-1]


def test_json_written_to_a_folder_leaves_no_temp_file(tmp_path):
    with pytest.raises(OSError):
        common.write_json(tmp_path, {"a": 1})
    assert list(tmp_path.iterdir()) == []


def test_outputs_honour_the_umask(tmp_path):
    old = os.umask(0o022)
    try:
        out, st = tmp_path / "r.exr", tmp_path / "r.json"
        assert cli.main(["render", "box", *TINY, "-o", str(out), "--stats", str(st)]) == 0
        for p in (out, st):
            assert stat.S_IMODE(p.stat().st_mode) == 0o644, (p, oct(p.stat().st_mode))
    finally:
        os.umask(old)


# ---------------------------------------------------------------------------------------------
# options that name nothing (item 7)


@pytest.mark.parametrize("opts, needle", [
    (["--width", "0"], "--width 0"),
    (["--height", "-3"], "--height -3"),
    (["--split-devices", "0"], "--split-devices 0"),
    (["--split-devices", "-1"], "--split-devices -1"),
    (["--device", ""], "--device ''"),
    (["--device", ",,"], "--device ',,'"),
])
def test_sizes_and_device_lists_that_name_nothing_are_refused(tmp_path, capsys, opts, needle):
    assert cli.main(["render", "box", "--spp", "1", "--quiet", "-o", str(tmp_path / "r.exr"), *opts]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("causticl: error:") and needle in err[0], err
    assert not (tmp_path / "r.exr").exists()


def test_api_refuses_device_lists_that_name_nothing():
    scene = causticl.load_scene("box", width=8, height=6)
    for device, split in ((",,", None), ("", None), ("cpu", 0), ("cpu", -1)):
        with pytest.raises(causticl.InputError):
            causticl.render(scene, method="pt", spp=1, device=device, split_devices=split, progress=False)


# ---------------------------------------------------------------------------------------------
# --resume checks what the checkpoint was made from (item 2), end to end


def test_resume_refuses_an_edited_scene_or_other_parameters(tmp_path):
    scene_file = tmp_path / "s.toml"
    scene_file.write_text(SCENE_TOML)
    out = tmp_path / "r.exr"
    ck = checkpoint_path(out)
    # An interrupted render's checkpoint (the API keeps it; the CLI removes it once finished).
    causticl.render(causticl.load_scene(scene_file), method="pt", spp=2, seed=3, progress=False, checkpoint=(ck, 0.0))
    base = ["render", scene_file, "--method", "pt", "--spp", "4", "--seed", "3", "--resume", "--quiet", "-o", out]
    one_error_line(run_cli(*base, "--set", "render.max_depth=4"), "--resume", "render.max_depth=8 (now 4)")
    scene_file.write_text(SCENE_TOML.replace("intensity = 10", "intensity = 12"))
    one_error_line(run_cli(*base), "--resume", "another scene", "emitters changed")
    scene_file.write_text(SCENE_TOML.replace("origin = [0, 1, 4]", "origin = [0, 1, 5]"))
    one_error_line(run_cli(*base), "camera changed")
    assert ck.exists() and not out.exists()
    scene_file.write_text(SCENE_TOML)
    proc = run_cli(*base)
    assert proc.returncode == 0, proc.stderr
    assert read_metadata(out)["spp"] == "4" and not ck.exists()


def test_resumed_time_budget_counts_the_time_already_spent(tmp_path):
    """Item 6: the budget is the total; the EXR's and the stats' time_s are the total too."""
    ck = tmp_path / "c.ckpt.npz"
    scene = causticl.load_scene("box", width=16, height=12)
    first = causticl.render(scene, method="pt", time=0.6, seed=1, progress=False, checkpoint=(ck, 0.0))
    spent = first.stats["time_s"]
    resumed = causticl.render(causticl.load_scene("box", width=16, height=12), method="pt", time=1.2, seed=1, progress=False, resume=ck)
    assert spent <= resumed.stats["time_s"] < 1.2 + 0.8, (spent, resumed.stats["time_s"])
    assert resumed.stats["spp"] >= first.stats["spp"]


# ---------------------------------------------------------------------------------------------
# the build cache and a concurrent `causticl cache clear` (item 3), end to end


def test_cache_clear_during_a_build_does_not_fail_the_render(tmp_path):
    cache_dir = tmp_path / "cache"
    env = {k: v for k, v in os.environ.items() if k != "POCL_CACHE_DIR"}
    env.update(CAUSTICL_CACHE_DIR=str(cache_dir), PYTHONPATH=str(REPO / "hostpy"))
    out = tmp_path / "cc.exr"
    render = subprocess.Popen([sys.executable, "-m", "causticl.commands.cli", "render", "ring", "--method", "pt", *TINY, "-o", str(out)],
                              env=env, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not (cache_dir / "pocl").exists() and render.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)  # PoCL's folder appears once its compiler runs
    clear = subprocess.run([sys.executable, "-m", "causticl.commands.cli", "cache", "clear"], env=env, capture_output=True, text=True, timeout=600)
    _, err = render.communicate(timeout=600)
    assert clear.returncode == 0, clear.stderr
    assert render.returncode == 0, err
    assert read_image(out).shape == (6, 8, 3) and np.isfinite(read_image(out)).all()
