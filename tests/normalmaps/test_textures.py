"""Procedural Gaussian normal maps, their blur, and normal-map EXR files."""

import numpy as np
import pytest

from causticl.errors import InputError
from causticl.normalmaps import procedural as textures


def slopes_of(normals):
    n = normals.astype(np.float64)
    return np.stack([-n[..., 0] / n[..., 2], -n[..., 1] / n[..., 2]], -1)


def seam_ratio(normals, axis):
    """Mean |rgb| difference across the wrap edge over the mean between interior neighbours
    (rgb = 0.5 (n + 1)), the seam measure of docs/scenes.md (0.037 vs 0.002 for the reference's
    non-tileable Gaussian map, 0.003 vs 0.0023 for its tileable waves map)."""
    rgb = 0.5 * (normals.astype(np.float64) + 1.0)
    edge = np.abs(np.take(rgb, 0, axis=axis) - np.take(rgb, -1, axis=axis)).mean()
    return edge / np.abs(np.diff(rgb, axis=axis)).mean()


def autocorr(a, dx, dy):
    a = a - a.mean()
    h, w = a.shape
    return (a[dy:, dx:] * a[: h - dy, : w - dx]).mean() / a.var()


@pytest.mark.parametrize(
    "std, ell, res, tileable",
    [
        (0.1, 8.0, (128, 128), False),
        ((0.05, 0.2), 4.0, (96, 64), True),
        (0.3, (3.0, 10.0), (128, 96), False),
        (0.02, 16.0, (200, 150), True),
    ],
)
def test_slope_std_is_the_requested_one(std, ell, res, tileable):
    n = textures.gaussian_normalmap(std, ell, res, tileable=tileable, seed=3)
    assert n.shape == (res[1], res[0], 3) and n.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(n.astype(np.float64), axis=-1), 1.0, atol=1e-6)
    measured = slopes_of(n).reshape(-1, 2).std(axis=0)
    np.testing.assert_allclose(measured, np.broadcast_to(std, 2), rtol=0.05)


def test_slopes_are_gaussian():
    s = textures.gaussian_slopes(0.1, 4.0, 256, seed=7)
    for z in (s[..., 0] / s[..., 0].std(), s[..., 1] / s[..., 1].std()):
        assert (z**4).mean() == pytest.approx(3.0, abs=0.2)  # kurtosis of a normal distribution
        assert (np.abs(z) < 1).mean() == pytest.approx(0.6827, abs=0.015)
        assert (np.abs(z) < 2).mean() == pytest.approx(0.9545, abs=0.01)


@pytest.mark.parametrize("ell", [2.0, 8.0])
def test_tileable_maps_have_no_seam(ell):
    for seed in range(3):
        tiled = textures.gaussian_normalmap(0.1, ell, (160, 96), tileable=True, seed=seed)
        for axis in (0, 1):
            assert seam_ratio(tiled, axis) < 1.5
        # the measure does see a seam: the same statistics without tiling
        if ell == 8.0:
            plain = textures.gaussian_normalmap(0.1, ell, (160, 96), tileable=False, seed=seed)
            assert min(seam_ratio(plain, 0), seam_ratio(plain, 1)) > 3.0


@pytest.mark.parametrize("ell", [4.0, 8.0, (4.0, 8.0)])
def test_correlation_length_as_documented(ell):
    lx, ly = np.broadcast_to(ell, 2)
    height = lambda dx, dy: np.exp(-(dx**2) / lx**2 - dy**2 / ly**2)  # noqa: E731
    offsets = [(0, int(ly // 2)), (0, int(ly)), (int(lx // 2), 0), (int(lx), 0)]
    got, want = np.zeros((2, len(offsets))), np.zeros((2, len(offsets)))
    seeds = range(4)
    for seed in seeds:
        s = textures.gaussian_slopes(0.1, ell, 256, seed=seed)
        for k, (dx, dy) in enumerate(offsets):
            got[0, k] += autocorr(s[..., 0], dx, dy) / len(seeds)
            got[1, k] += autocorr(s[..., 1], dx, dy) / len(seeds)
            want[0, k] = (1 - 2 * dx**2 / lx**2) * height(dx, dy)
            want[1, k] = (1 - 2 * dy**2 / ly**2) * height(dx, dy)
    np.testing.assert_allclose(got, want, atol=0.05)


def test_same_seed_same_map():
    a = textures.gaussian_normalmap(0.1, 5.0, (40, 30), seed=11)
    b = textures.gaussian_normalmap(0.1, 5.0, (40, 30), seed=11)
    c = textures.gaussian_normalmap(0.1, 5.0, (40, 30), seed=12)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 0.05
    t1 = textures.gaussian_normalmap(0.1, 5.0, 32, tileable=True, seed=11)
    np.testing.assert_array_equal(t1, textures.gaussian_normalmap(0.1, 5.0, 32, tileable=True, seed=11))


def test_bad_parameters_are_input_errors():
    for args in ((-0.1, 4.0, 16), (0.1, 0.0, 16), (0.1, 4.0, (16, 0)), (0.1, 4.0, 2.5)):
        with pytest.raises(InputError):
            textures.gaussian_normalmap(*args)
    with pytest.raises(InputError, match="too long"):
        textures.gaussian_normalmap(0.1, 1e6, 8, tileable=True)
    with pytest.raises(InputError):
        textures.blur_normalmap(textures.gaussian_normalmap(0.1, 4.0, 16), -1.0)


# ---- blur ---------------------------------------------------------------------------------------


def direct_blur(s, sigma, wrap):
    """Spatial convolution with a sampled Gaussian (8 sigma half-width), separable."""
    k = int(np.ceil(8 * sigma))
    g = np.exp(-0.5 * (np.arange(-k, k + 1) / sigma) ** 2)
    g /= g.sum()
    out = s
    for axis in (0, 1):
        if wrap:
            out = sum(w * np.roll(out, j, axis=axis) for j, w in zip(range(-k, k + 1), g))
        else:
            pad = [(0, 0)] * out.ndim
            pad[axis] = (k, k)
            p = np.pad(out, pad, mode="symmetric")
            n = out.shape[axis]
            out = sum(w * np.take(p, np.arange(n) + k - j, axis=axis) for j, w in zip(range(-k, k + 1), g))
    return out


def test_blur_radius_zero_is_identity():
    n = textures.gaussian_normalmap(0.2, 3.0, (24, 20), seed=1)
    np.testing.assert_array_equal(textures.blur_normalmap(n, 0.0), n)
    np.testing.assert_array_equal(textures.blur_normalmap(n, 0, wrap=True), n)


@pytest.mark.parametrize("wrap", [False, True])
def test_blur_lowers_slope_std_monotonically(wrap):
    n = textures.gaussian_normalmap(0.2, 3.0, (64, 48), tileable=wrap, seed=2)
    stds = [slopes_of(textures.blur_normalmap(n, r, wrap=wrap)).std(axis=(0, 1)) for r in (0, 0.25, 0.5, 1, 2, 4, 8, 16)]
    assert np.all(np.diff(np.array(stds), axis=0) < 0.0)
    assert np.all(stds[-1] < 0.1 * stds[0])


@pytest.mark.parametrize("wrap", [False, True])
def test_blur_is_the_gaussian_convolution(wrap, rng):
    s = rng.normal(0.0, 0.2, (40, 56, 2))
    np.testing.assert_allclose(textures.blur_slopes(s, 3.0, wrap=wrap), direct_blur(s, 3.0, wrap), atol=1e-10)
    # blurs compose: radius 2 then 1.5 is radius 2.5
    twice = textures.blur_slopes(textures.blur_slopes(s, 2.0, wrap=wrap), 1.5, wrap=wrap)
    np.testing.assert_allclose(twice, textures.blur_slopes(s, 2.5, wrap=wrap), atol=1e-12)
    np.testing.assert_allclose(textures.blur_slopes(s, 3.0, wrap=wrap).mean(axis=(0, 1)), s.mean(axis=(0, 1)), atol=1e-12)


def test_blur_keeps_tileable_maps_seamless():
    n = textures.gaussian_normalmap(0.2, 4.0, (96, 64), tileable=True, seed=5)
    b = textures.blur_normalmap(n, 3.0, wrap=True)
    assert max(seam_ratio(b, 0), seam_ratio(b, 1)) < 1.5


# ---- files --------------------------------------------------------------------------------------


def test_exr_round_trip(tmp_path):
    import OpenImageIO as oiio

    n = textures.gaussian_normalmap(0.3, 3.0, (33, 17), seed=9)
    path = tmp_path / "nm.exr"
    textures.write_normalmap_exr(path, n)
    inp = oiio.ImageInput.open(str(path))
    spec = inp.spec()
    raw = inp.read_image("float")
    inp.close()
    assert (spec.width, spec.height, spec.nchannels) == (33, 17, 3)
    assert list(spec.channelnames) == ["R", "G", "B"] and spec.format == oiio.FLOAT
    np.testing.assert_allclose(raw, 0.5 * (n.astype(np.float64) + 1.0), atol=1e-7)
    np.testing.assert_allclose(textures.read_normalmap_exr(path), n, atol=2e-7)


def test_recipe():
    recipe = {"slope_std": 0.1, "correlation_length": 4.0, "resolution": (32, 24), "tileable": True, "seed": 2, "blur": 1.5}
    want = textures.blur_normalmap(textures.gaussian_normalmap(0.1, 4.0, (32, 24), tileable=True, seed=2), 1.5, wrap=True)
    np.testing.assert_array_equal(textures.normalmap_from_recipe(recipe), want)
    with pytest.raises(InputError, match="colour"):
        textures.normalmap_from_recipe({**recipe, "colour": 1})
    with pytest.raises(InputError, match="resolution"):
        textures.normalmap_from_recipe({"slope_std": 0.1, "correlation_length": 4.0})
