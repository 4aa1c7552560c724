"""Mitsuba 3's envmap (kernels/scene/envmap.h, upload/envmap.py) direction by direction: the
radiance against Mitsuba 3's own emitter eval (its lat-long convention, bilinear lookup, seam,
poles, padding of tiny maps, sRGB files, to_world), and the luminance sampler against float64
numpy: its density is each cell's mean corner luminance over the map's luminance-weighted solid
angle, integrates to 1, and the sampled directions fill the cells as that density says."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pathlib import Path

from envmaps import write_map
from kernel_harness import build, run

from causticl.scene import model
from causticl.scene.envmap import read_envmap
from causticl.upload.envmap import envmap_arrays, mean_radiance

pytestmark = pytest.mark.filterwarnings("ignore::pyopencl.RepeatedKernelRetrieval")

# Mitsuba 3's luminance weights (core/spectrum.h), written out here as the oracle's own.
LUM = np.array([0.212671, 0.715160, 0.072169])
# Both renderers find the lookup position in float32 (atan2, acos, times the width): it agrees to
# about 1e-6 of a texel, times the map's change per texel (up to its range, 3 here).
EVAL_RTOL, EVAL_ATOL = 1e-4, 1e-5


def rotation(axis, degrees) -> np.ndarray:
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    t = math.radians(degrees)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    m = np.eye(4)
    m[:3, :3] = np.eye(3) + math.sin(t) * k + (1 - math.cos(t)) * (k @ k)
    return m


TO_WORLD = rotation([1, 0, 0], 40) @ rotation([0, 1, 0], -70) @ rotation([0.3, 0.2, 1.0], 25)


class EnvKernels:
    def __init__(self, cl_env):
        self.env = cl_env
        src = (Path(__file__).resolve().parent / "cl" / "envmap_test.cl").read_text()
        self.prog = build(cl_env, src, {"HAS_ENVMAP": 1}, name="tests/envmap_test.cl")

    @staticmethod
    def buffers(data, to_world=np.eye(4), scale=1.0):
        e = model.Emitter(kind="envmap", data=np.asarray(data, np.float32), to_world=to_world, scale=scale)
        a = envmap_arrays(model.Scene(emitters=[e]))
        return a["env_info"], a["env_texels"], a["env_tables"]

    def eval(self, bufs, dirs):
        d = np.zeros((len(dirs), 4), np.float32)
        d[:, :3] = dirs
        out = np.zeros((len(dirs), 4), np.float32)
        run(self.env, self.prog, "envmap_eval_test", len(dirs), *bufs, d, out, np.int32(len(dirs)))
        return out[:, :3].astype(np.float64), out[:, 3].astype(np.float64)

    def sample(self, bufs, n, seed):
        dir_pdf = np.zeros((n, 4), np.float32)
        rad = np.zeros((n, 4), np.float32)
        run(self.env, self.prog, "envmap_sample_test", n, *bufs, np.uint32(seed), dir_pdf, rad, np.int32(n))
        return dir_pdf[:, :3].astype(np.float64), dir_pdf[:, 3].astype(np.float64), rad[:, :3].astype(np.float64)


@pytest.fixture(scope="module")
def ek(cl_env):
    return EnvKernels(cl_env)


def unit_sphere(n, rng):
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def special_local_directions() -> np.ndarray:
    """The map's seam (u = 0 at local -z, from both sides), its axes, and directions within the
    first and last bands, next to the poles. (At a pole itself u, and with it the radiance of
    Mitsuba's model, is undefined: float rounding of to_world picks a column.)"""
    eps = 1e-4
    out = [[0, 0, -1], [eps, 0.3, -1], [-eps, 0.3, -1], [1, 0, 0], [-1, 0, 0], [0, 0, 1],
           [0.02, 0.999, -0.01], [-0.03, -0.998, 0.02], [0.01, 0.9999, 0.02], [-0.01, -0.9999, -0.01]]
    out = np.array(out, float)
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def mitsuba_eval(path, to_world, scale, dirs) -> np.ndarray:
    mi = pytest.importorskip("mitsuba")
    mi.set_variant("scalar_rgb")
    em = mi.load_dict({"type": "envmap", "filename": str(path), "scale": scale, "to_world": mi.ScalarTransform4f(to_world.tolist())})
    out = np.zeros((len(dirs), 3))
    for k, d in enumerate(dirs):
        si = mi.SurfaceInteraction3f()
        si.wi = mi.Vector3f(*(-d))
        out[k] = np.array(em.eval(si))
    return out


MAPS = {
    # name: (height, width, file suffix, scale, to_world)
    "random 13x7": (7, 13, ".exr", 1.0, TO_WORLD),
    "random 40x21 scaled": (21, 40, ".exr", 2.5, np.eye(4)),
    "one texel (padded)": (1, 1, ".exr", 1.0, TO_WORLD),
    "one row (padded)": (1, 5, ".exr", 1.0, np.eye(4)),
    "two rows (padded)": (2, 3, ".hdr", 1.0, rotation([0, 0, 1], 90)),
    "sRGB png": (6, 9, ".png", 1.0, TO_WORLD),
}


@pytest.mark.parametrize("name", MAPS)
def test_eval_agrees_with_mitsuba(name, ek, tmp_path, rng):
    """The radiance each world direction sees, against Mitsuba 3's EnvironmentMapEmitter::eval of
    the same file: the lat-long mapping, bilinear filtering across the seam and at the poles,
    Mitsuba's padding of maps under 2 x 3 texels, sRGB decoding of 8-bit files, scale and to_world."""
    h, w, suffix, scale, to_world = MAPS[name]
    data = rng.uniform(0.0, 1.0 if suffix == ".png" else 3.0, (h, w, 3)).astype(np.float32)
    path = write_map(tmp_path / f"env{suffix}", data)
    texels = read_envmap(path)
    dirs = np.concatenate([unit_sphere(600, rng), special_local_directions() @ to_world[:3, :3].T])
    ours, _ = ek.eval(ek.buffers(texels, to_world, scale), dirs)
    theirs = mitsuba_eval(path, to_world, scale, dirs)
    assert theirs.max() > 0.1
    np.testing.assert_allclose(ours, theirs, rtol=EVAL_RTOL, atol=EVAL_ATOL * scale)


# ---- the sampler, against float64 numpy --------------------------------------------------------

def np_bands(h):
    theta = np.pi * np.arange(h) / (h - 1)
    return np.cos(theta)


def np_cell_pdf(data) -> np.ndarray:
    """(H - 1, W) density envmap.h documents for each cell (padding aside): mean corner luminance
    over the sum of mean corner luminance times solid angle."""
    lum = data.astype(np.float64) @ LUM
    h, w = lum.shape
    mean = 0.25 * (lum[:-1, :] + lum[1:, :] + np.roll(lum[:-1, :], -1, axis=1) + np.roll(lum[1:, :], -1, axis=1))
    z = np_bands(h)
    omega = (2 * np.pi / w) * (z[:-1] - z[1:])[:, None]
    return mean / (mean * omega).sum(), omega


def local_to_cells(local, w, h):
    """(column, band, u-half, z-half) of local directions, in float64."""
    u = np.mod(np.arctan2(local[:, 0], -local[:, 2]) / (2 * np.pi), 1.0)
    fx = u * w - 0.5
    i = np.floor(fx).astype(int)
    fu = fx - i
    i = np.mod(i, w)
    z = np_bands(h)
    j = np.clip(np.searchsorted(-z, -local[:, 1], side="right") - 1, 0, h - 2)
    fz = (z[j] - local[:, 1]) / (z[j] - z[j + 1])
    return i, j, (fu >= 0.5).astype(int), (fz >= 0.5).astype(int)


def sparse_map(rng, h=9, w=12):
    """A map with a bright patch, a black band and black columns: cells of very different
    weight and cells of none."""
    data = rng.uniform(0.05, 1.0, (h, w, 3))
    data[2, 7:9] = [30.0, 20.0, 10.0]
    data[5:7] = 0.0
    data[:, 0:2] = 0.0
    return data.astype(np.float32)


def test_pdf_is_each_cells_luminance_and_integrates_to_one(ek, rng):
    data = sparse_map(rng)
    h, w = data.shape[:2]
    bufs = ek.buffers(data, TO_WORLD)
    want, omega = np_cell_pdf(data)
    # every cell's centre (in u and in cos(theta)), as a world direction
    z = np_bands(h)
    jj, ii = np.meshgrid(np.arange(h - 1), np.arange(w), indexing="ij")
    zc = 0.5 * (z[jj] + z[jj + 1])
    phi = 2 * np.pi * (ii + 1.0) / w
    st = np.sqrt(1 - zc**2)
    local = np.stack([np.sin(phi) * st, zc, -np.cos(phi) * st], axis=-1).reshape(-1, 3)
    _, pdf = ek.eval(bufs, local @ TO_WORLD[:3, :3].T)
    pdf = pdf.reshape(h - 1, w)
    np.testing.assert_allclose(pdf, want, rtol=1e-4, atol=0)
    assert (pdf[want == 0] == 0).all() and (want == 0).sum() == 19  # band 5 and column 0
    assert abs((pdf * omega).sum() - 1.0) < 1e-5
    # and over a fine grid of directions that ignores the cells: the midpoint rule in (phi, cos)
    n_phi, n_z = 1024, 512
    zq = 1 - (np.arange(n_z) + 0.5) * (2.0 / n_z)
    pq = 2 * np.pi * (np.arange(n_phi) + 0.5) / n_phi
    zq, pq = np.meshgrid(zq, pq, indexing="ij")
    sq = np.sqrt(1 - zq**2)
    grid = np.stack([np.sin(pq) * sq, zq, np.cos(pq) * sq], axis=-1).reshape(-1, 3)
    _, pdf_q = ek.eval(bufs, grid)
    assert abs(pdf_q.sum() * 4 * np.pi / len(grid) - 1.0) < 5e-3


def test_samples_fill_the_cells_as_the_pdf_says(ek, rng):
    """2^19 samples binned by cell and by quarter of a cell (halves in u and in cos(theta)): a
    chi-square test against the float64 cell probabilities, uniform in solid angle within a cell;
    black cells get no sample; each sample's pdf is its cell's density, and the radiance it
    returns is eval's in its direction (eval is checked against Mitsuba above)."""
    from scipy import stats

    data = sparse_map(rng)
    h, w = data.shape[:2]
    bufs = ek.buffers(data, TO_WORLD, scale=1.7)
    n = 1 << 19
    dirs, pdf, rad = ek.sample(bufs, n, seed=11)
    assert np.all(np.abs(np.linalg.norm(dirs, axis=1) - 1) < 1e-5)
    local = dirs @ TO_WORLD[:3, :3]
    i, j, hu, hz = local_to_cells(local, w, h)
    want, omega = np_cell_pdf(data)
    p_cell = want * omega
    counts = np.zeros((h - 1, w, 2, 2))
    np.add.at(counts, (j, i, hu, hz), 1)
    expected = np.repeat(np.repeat(p_cell[:, :, None, None], 2, axis=2), 2, axis=3) * n / 4
    assert counts[expected == 0].sum() == 0
    live = expected > 0
    chi2 = float((((counts - expected) ** 2)[live] / expected[live]).sum())
    dof = int(live.sum()) - 1
    p_value = stats.chi2.sf(chi2, dof)
    print(f"envmap samples: chi2 {chi2:.1f} over {dof} dof, p = {p_value:.3g}")
    assert p_value > 1e-4
    # the sample's pdf is its cell's (away from cell edges, where float rounding may place the
    # direction in the neighbour)
    np.testing.assert_allclose(np.median(pdf / want[j, i]), 1.0, rtol=1e-5)
    assert np.mean(np.isclose(pdf, want[j, i], rtol=1e-4)) > 0.999
    # the radiance it returns is what eval sees in its direction
    seen, pdf_eval = ek.eval(bufs, dirs[:4096])
    np.testing.assert_allclose(rad[:4096], seen, rtol=1e-4, atol=1e-6)
    assert np.mean(np.isclose(pdf[:4096], pdf_eval, rtol=1e-5)) > 0.999


def test_black_map_samples_uniformly_and_sends_nothing(ek):
    bufs = ek.buffers(np.zeros((4, 8, 3), np.float32))
    dirs, pdf, rad = ek.sample(bufs, 4096, seed=3)
    assert (rad == 0).all()
    np.testing.assert_allclose(pdf, 1 / (4 * np.pi), rtol=1e-5)
    _, pdf_eval = ek.eval(bufs, dirs)
    np.testing.assert_allclose(pdf_eval, 1 / (4 * np.pi), rtol=1e-5)


def test_mean_radiance_of_constant_and_polar_maps():
    """The light-selection weight: a constant map's own value times scale; a map bright in its
    first row only, the first band's cells (half their corners lit) over its solid angle."""
    e = model.Emitter(kind="envmap", data=np.full((5, 8, 3), 0.75, np.float32), scale=2.0)
    assert mean_radiance(e) == pytest.approx(1.5, rel=1e-12)
    data = np.zeros((5, 8, 3), np.float32)
    data[0] = 1.0
    e = model.Emitter(kind="envmap", data=data)
    band = 2 * np.pi * (1 - math.cos(math.pi / 4))
    assert mean_radiance(e) == pytest.approx(0.5 * band / (4 * np.pi), rel=1e-12)
