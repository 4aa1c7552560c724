"""`causticl compare`: equal-time renders of several methods against a reference,
results.json, the error-vs-time plot and the image grid. The checks recompute what the command
reports from the files it wrote (float64 numpy), and place the inset by brute force."""

from __future__ import annotations

import json

import numpy as np
import pytest

from causticl.commands import cli
from causticl.errors import InputError
from causticl.commands.compare import ERROR_CLIP_QUANTILE, INSET_FRACTION, MIN_INSET, choose_inset, trimmed_rmse
from causticl.imageio import read_image, write_image
from causticl.rendering.engine import render
from causticl.scene import load_scene

W, H = 32, 24
TIME = 2.0
METHODS = ["pt", "sms", "reuse"]
# PT converges on gold-ring: 2048 spp at 32 x 24 is a second of rendering and leaves the
# reference's noise well under the 2-second renders' error.
REF_SPP = 2048
REF_SEED = 99  # not the comparison's seed (0): the PT run must not share the reference's samples
# A method's time is its budget plus at most the end of a pass already started; the passes
# are sized so that the overshoot is a fraction of the budget.
TIME_OVERSHOOT = 1.5
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    scene = load_scene("gold-ring", width=W, height=H)
    img = render(scene, method="pt", spp=REF_SPP, seed=REF_SEED, progress=False, device="cpu").image
    path = tmp_path_factory.mktemp("ref") / "gold-ring.exr"
    write_image(path, img, metadata={"method": "pt", "spp": REF_SPP, "seed": REF_SEED})
    return path


@pytest.fixture(scope="module")
def compared(reference, tmp_path_factory):
    out = tmp_path_factory.mktemp("compare")
    rc = cli.main([
        "compare", "gold-ring", "--reference", str(reference), "--time", str(TIME), "--methods", ",".join(METHODS),
        "--out", str(out), "--width", str(W), "--height", str(H), "--device", "cpu", "--quiet",
    ])
    assert rc == 0
    return out, json.loads((out / "results.json").read_text())


def test_compare_writes_results_plot_grid_and_images(compared):
    out, res = compared
    for name in ("error_vs_time.png", "grid.png"):
        data = (out / name).read_bytes()
        assert data[:8] == PNG_MAGIC, name
        img = read_image(out / name)
        assert img.shape[0] > 100 and img.shape[1] > 100, (name, img.shape)
    assert list(res["methods"]) == METHODS
    assert (res["width"], res["height"], res["time_budget_s"]) == (W, H, TIME)
    for m in METHODS:
        r = res["methods"][m]
        assert (out / r["image"]).is_file()
        assert r["spp"] >= 1 and r["nonfinite_samples"] == 0
    assert res["methods"]["pt"]["newton_iterations_mean"] is None
    for m in ("sms", "reuse"):
        assert res["methods"][m]["walks"] > 0 and 1.0 <= res["methods"][m]["newton_iterations_mean"] <= 20.0


def test_each_method_gets_the_same_time(compared):
    _, res = compared
    for m, r in res["methods"].items():
        assert TIME <= r["time_s"] <= TIME * TIME_OVERSHOOT, (m, r["time_s"])


def test_reported_rmse_matches_the_written_images(compared, reference):
    out, res = compared
    ref = read_image(reference).astype(np.float64)
    for m, r in res["methods"].items():
        img = read_image(out / r["image"]).astype(np.float64)
        rmse = np.sqrt(np.mean((img - ref) ** 2))
        relmse = np.mean((img - ref) ** 2 / (ref**2 + 1e-2))
        assert r["rmse"] == pytest.approx(rmse, rel=1e-6), m
        assert r["relmse"] == pytest.approx(relmse, rel=1e-6), m
        sq = np.sort(((img - ref) ** 2).sum(axis=2).ravel())
        keep = len(sq) - int(res["trim_fraction"] * len(sq))
        assert r["rmse_trimmed"] == pytest.approx(np.sqrt(sq[:keep].sum() / (keep * 3)), rel=1e-6), m


def test_error_falls_with_time_and_curves_end_at_the_final_rmse(compared):
    _, res = compared
    for m, r in res["methods"].items():
        prog = r["progress"]
        assert len(prog) >= 3, (m, prog)
        t = np.array([p["time_s"] for p in prog])
        e = np.array([p["rmse"] for p in prog])
        spp = [p["spp"] for p in prog]
        assert np.all(np.diff(t) > 0) and spp == sorted(spp), m
        assert prog[-1]["rmse"] == r["rmse"] and prog[-1]["spp"] == r["spp"] and prog[-1]["time_s"] == r["time_s"], m
        slope = np.polyfit(np.log(t), np.log(e), 1)[0]
        assert slope < 0.0 and e[-1] < e[0], (m, slope, e)


def test_reference_of_another_size_is_exit_2(reference, tmp_path, capsys):
    small = tmp_path / "small.exr"
    write_image(small, read_image(reference)[: H // 2, : W // 2])
    rc = cli.main(["compare", "gold-ring", "--reference", str(small), "--time", "1", "--out", str(tmp_path / "o"), "--width", str(W), "--height", str(H), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert len(err) == 1 and err[0].startswith("causticl: error:") and f"{W}x{H}" in err[0], err
    assert not (tmp_path / "o" / "results.json").exists()


def test_compare_without_a_size_renders_at_the_references(reference, tmp_path):
    """A reference whose size differs from the scene's default was refused."""
    small = tmp_path / "small.exr"
    write_image(small, read_image(reference)[: H // 2, : W // 2])
    out = tmp_path / "o"
    assert cli.main(["compare", "gold-ring", "--reference", str(small), "--time", "0.2", "--methods", "pt", "--out", str(out), "--quiet"]) == 0
    res = json.loads((out / "results.json").read_text())
    assert (res["width"], res["height"]) == (W // 2, H // 2)


def test_reference_must_be_a_finite_exr(reference, tmp_path):
    """A PNG or an all-NaN EXR was accepted (then rmse: nan), and the size
    message did not name the file."""
    scene = load_scene("gold-ring", width=W, height=H)
    png = tmp_path / "r.png"
    write_image(png, read_image(reference))
    with pytest.raises(InputError, match=r"--reference .*r\.png: a reference must be a linear EXR"):
        render(scene, method="pt", spp=1, reference=png, progress=False)
    nan = tmp_path / "nan.exr"
    write_image(nan, np.full((H, W, 3), np.nan, np.float32))
    with pytest.raises(InputError, match=rf"--reference .*nan\.exr: {W * H} of its {W * H} pixels are not finite"):
        render(scene, method="pt", spp=1, reference=nan, progress=False)
    small = tmp_path / "small.exr"
    write_image(small, read_image(reference)[: H // 2, : W // 2])
    with pytest.raises(InputError, match=r"--reference .*small\.exr: image is"):
        render(scene, method="pt", spp=1, reference=small, progress=False)


def test_missing_reference_is_exit_2(tmp_path, capsys):
    rc = cli.main(["compare", "gold-ring", "--reference", str(tmp_path / "none.exr"), "--time", "1", "--out", str(tmp_path / "o"), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "no such file" in err[0], err


def test_unknown_method_is_exit_2(reference, tmp_path, capsys):
    rc = cli.main(["compare", "gold-ring", "--reference", str(reference), "--time", "1", "--methods", "pt,nope", "--out", str(tmp_path), "--quiet"])
    assert rc == 2 and "nope" in capsys.readouterr().err


# ---------------------------------------------------------------------------------------------
# inset placement, against a brute-force search over all windows


def _best_window_sum(score: np.ndarray, side: int) -> float:
    h, w = score.shape
    return max(score[y : y + side, x : x + side].sum() for y in range(h - side + 1) for x in range(w - side + 1))


def _window_sum(score: np.ndarray, inset: dict) -> float:
    x, y, s = inset["x"], inset["y"], inset["size"]
    return score[y : y + s, x : x + s].sum()


def _lum(img):
    return np.asarray(img, np.float64) @ np.array([0.2126, 0.7152, 0.0722])


def _rel_err(ref, images):
    r = ref.astype(np.float64)
    err = np.mean([(((x.astype(np.float64) - r) ** 2) / (r**2 + 1e-2)).sum(axis=2) for x in images], axis=0)
    return np.minimum(err, np.quantile(err, ERROR_CLIP_QUANTILE))


def test_inset_goes_where_methods_err_most_within_the_caustics(rng):
    h, w = 40, 64
    ref = rng.uniform(0.2, 0.3, (h, w, 3)).astype(np.float32)
    caustic = np.zeros((h, w, 3), np.float32)
    caustic[25:31, 44:52] = 0.8 * ref[25:31, 44:52]  # the caustic: 80 % of the light there
    method = ref + rng.normal(0.0, 0.005, ref.shape).astype(np.float32)
    method[25:31, 44:52] += 0.1  # wrong in the caustic
    method[2:10, 2:10] += 0.3  # more wrong outside it: a diffuse region, not what the inset is for
    inset = choose_inset(ref, [method], caustic)
    side = round(min(h, w) * INSET_FRACTION)
    frac = np.clip(_lum(caustic) / _lum(ref), 0.0, 1.0)
    score = _rel_err(ref, [method]) * frac
    assert inset["size"] == side
    assert _window_sum(score, inset) == pytest.approx(_best_window_sum(score, side), rel=1e-9)  # ties: any best window
    assert inset["x"] <= 44 and inset["x"] + side >= 52 and inset["y"] <= 25 and inset["y"] + side >= 31
    assert "caustic" in inset["rule"]


def test_inset_of_methods_equal_to_the_reference_is_the_brightest_caustic(rng):
    h, w = 40, 40
    ref = rng.uniform(0.2, 0.3, (h, w, 3)).astype(np.float32)
    caustic = np.zeros_like(ref)
    caustic[3:9, 28:34] = 0.5 * ref[3:9, 28:34]
    inset = choose_inset(ref, [ref.copy(), ref.copy()], caustic)
    side = round(min(h, w) * INSET_FRACTION)
    assert _window_sum(_lum(caustic), inset) == pytest.approx(_best_window_sum(_lum(caustic), side), rel=1e-9)
    assert "brightest" in inset["rule"]


def test_trimmed_rmse_leaves_out_the_worst_pixels(rng):
    ref = np.zeros((100, 100, 3), np.float32)
    img = ref + 0.01
    img[5, 7] = 80.0  # one firefly: 1e-4 of the pixels, within the trimmed 0.1 %
    assert trimmed_rmse(img, ref) == pytest.approx(0.01, rel=1e-6)
    assert np.sqrt(np.mean((img.astype(np.float64) - ref) ** 2)) > 0.7


def test_inset_without_caustics_layer_goes_where_methods_err_most(rng):
    h, w = 48, 48
    ref = np.full((h, w, 3), 0.3, np.float32)
    a = ref + rng.normal(0.0, 0.01, ref.shape).astype(np.float32)
    b = ref + rng.normal(0.0, 0.01, ref.shape).astype(np.float32)
    a[6:14, 30:38] += 0.4  # both methods wrong here
    b[8:12, 31:37] += 0.3
    a[40, 2] += 50.0  # a firefly: clipped, must not win
    inset = choose_inset(ref, [a, b], None)
    side = max(MIN_INSET, round(min(h, w) * INSET_FRACTION))
    score = _rel_err(ref, [a, b])
    assert _window_sum(score, inset) == pytest.approx(_best_window_sum(score, side), rel=1e-9)
    assert 30 - side < inset["x"] <= 30 and 6 - side < inset["y"] <= 8
