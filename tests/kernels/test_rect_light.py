"""Rectangle emitters in next-event estimation (kernels/geometry/spherical_rectangle.h,
kernels/scene/lights.h): light_sample draws directions uniformly in the solid angle the
rectangle subtends (Urena et al. 2013), against float64 numpy: every direction hits the
rectangle, the density is 1 / solid angle (Van Oosterom and Strackee's formula for its two
triangles), the samples fill cells of the rectangle in proportion to their solid angles
(chi-square), and area_light_pdf gives the same density for the same point. A tiny solid angle
(far, or nearly in the rectangle's plane) and a sheared rectangle fall back to area sampling,
with the area density d^2 / (A cos) in both functions."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from kernel_harness import build, run
from scipy import stats

from causticl.scene import load_scene
from causticl.upload import scenegpu
from causticl.upload.features import derive_features

pytestmark = pytest.mark.filterwarnings("ignore::pyopencl.RepeatedKernelRetrieval")

N = 30000  # samples per reference point
CELLS = 6  # the chi-square grid is CELLS x CELLS cells of the rectangle
# float32 solid angle (relative) and positions (relative to the rectangle's size)
PDF_RTOL, POS_ATOL = 2e-5, 2e-5
# The p-value below which a chi-square fails: the random numbers are seeded, so this only
# guards against a distribution that is off.
CHI2_MIN_P = 1e-4


def f32(p) -> np.ndarray:
    """A point as the kernel receives it (float32), in float64."""
    return np.asarray(p, np.float32).astype(np.float64)


def rotation(axis, degrees) -> np.ndarray:
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    t = math.radians(degrees)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(t) * k + (1 - math.cos(t)) * (k @ k)


def to_world(shear: float = 0.0) -> np.ndarray:
    """A rotated rectangle of 1.4 x 0.6 (half-widths 0.7, 0.3), optionally sheared in its plane."""
    m = np.eye(4)
    lin = np.diag([0.7, 0.3, 1.0])
    lin[0, 1] = shear
    m[:3, :3] = rotation([0.3, -1.0, 0.5], 37) @ lin
    m[:3, 3] = [0.4, 1.1, -0.6]
    return m


SCENE = """<scene version="3.0.0">
    <sensor type="perspective">
        <transform name="to_world"><lookat origin="0, 0, 5" target="0, 0, 0" up="0, 1, 0"/></transform>
        <film type="hdrfilm"><integer name="width" value="8"/><integer name="height" value="8"/></film>
    </sensor>
    <shape type="rectangle">
        <transform name="to_world"><matrix value="{m}"/></transform>
        <emitter type="area"><rgb name="radiance" value="1, 1, 1"/></emitter>
    </shape>
</scene>
"""


class RectLight:
    """The rectangle light of to_world `m` on the device, and its geometry in float64."""

    def __init__(self, cl_env, tmp_path: Path, m: np.ndarray):
        path = tmp_path / "rect.xml"
        path.write_text(SCENE.format(m=" ".join(f"{v:.17g}" for v in m.reshape(-1))))
        scene = load_scene(path)
        features = derive_features(scene, "pt")
        device, ctx, _ = cl_env
        host = scenegpu.host_scene(scene, features)
        self.dev = scenegpu.upload(host, features, ctx, device)
        src = (Path(__file__).resolve().parent / "cl" / "rect_light_test.cl").read_text()
        gen = {"generated/scene_args.h": scenegpu.scene_args_header(features)}
        self.prog = build(cl_env, src, features.defines, name="tests/rect_light_test.cl", generated=gen)
        self.env = cl_env
        self.c, self.ax, self.ay = m[:3, 3], m[:3, 0], m[:3, 1]
        n = np.cross(self.ax, self.ay)
        self.area = 4.0 * np.linalg.norm(n)
        self.n = n / np.linalg.norm(n)  # Mitsuba's rectangle emits toward +z of its frame

    def world(self, a, b, h) -> np.ndarray:
        """The point at local (a, b) of the rectangle's frame (in its half-widths), height h above."""
        return self.c + a * self.ax + b * self.ay + h * self.n

    def local(self, p) -> np.ndarray:
        """(x, y) of points p in the rectangle's [-1, 1]^2 parametrisation and height above it."""
        minv = np.linalg.inv(np.stack([self.ax, self.ay, self.n], axis=1))
        return (np.asarray(p, np.float64) - self.c) @ minv.T

    def corners(self, x0=-1.0, x1=1.0, y0=-1.0, y1=1.0) -> np.ndarray:
        return np.array([self.c + x * self.ax + y * self.ay for x, y in ((x0, y0), (x1, y0), (x1, y1), (x0, y1))])

    def sample(self, ref, n, seed):
        rng = np.random.default_rng(seed)
        refs = np.zeros((n, 4), np.float32)
        refs[:, :3] = ref
        us = np.zeros((n, 4), np.float32)
        us[:, :3] = rng.random((n, 3), dtype=np.float32)
        out_p = np.zeros((n, 4), np.float32)
        out_w = np.zeros((n, 4), np.float32)
        dv = self.dev.args
        run(self.env, self.prog, "rect_light_sample_test", n, *dv, refs, us, out_p, out_w, np.int32(n))
        return out_p[:, :3].astype(np.float64), out_p[:, 3], out_w[:, :3].astype(np.float64), out_w[:, 3]


def solid_angle(ref, quad) -> float:
    """Van Oosterom and Strackee: tan(omega / 2) = |a . (b x c)| / (abc + (a.b)c + (a.c)b + (b.c)a),
    for the triangles (0, 1, 2) and (0, 2, 3) of the quad, in float64."""

    def tri(a, b, c):
        la, lb, lc = (np.linalg.norm(v) for v in (a, b, c))
        num = abs(np.dot(a, np.cross(b, c)))
        den = la * lb * lc + np.dot(a, b) * lc + np.dot(a, c) * lb + np.dot(b, c) * la
        return 2.0 * math.atan2(num, den)

    v = np.asarray(quad, np.float64) - np.asarray(ref, np.float64)
    return tri(v[0], v[1], v[2]) + tri(v[0], v[2], v[3])


# Reference points (local a, b in half-widths; height h in world units) well inside the range
# sampled by solid angle (closer than 1 / 0.3 half-diagonals, above 1e-3 sr and below 6.2, and
# higher over the plane than 0.05 of the farthest extent from their foot): above the middle, off
# a corner, close above an edge, low beside it, low farther away, and high (2.7 half-diagonals).
SOLID_ANGLE_REFS = [(0.0, 0.0, 0.5), (1.7, -1.9, 0.3), (0.9, 0.2, 0.08), (1.05, 0.2, 0.1), (2.5, 0.5, 0.2), (0.5, 1.0, 2.0)]
# Far away (solid angle 4e-5 sr), small for its distance (5.7 half-diagonals, 0.04 sr), nearly in
# the plane (2e-4 sr), and close beside an edge but nearly in the plane (0.15 sr, height 0.002
# of the extent): sampled by area.
AREA_REFS = [(80.0, 60.0, 120.0), (2.0, 3.0, 4.0), (6.0, 0.3, 0.02), (1.05, 0.2, 0.003)]


@pytest.fixture(scope="module")
def rect(cl_env, tmp_path_factory):
    return RectLight(cl_env, tmp_path_factory.mktemp("rect"), to_world())


@pytest.mark.parametrize("k", range(len(SOLID_ANGLE_REFS)))
def test_rect_light_samples_by_solid_angle(rect, k):
    ref = f32(rect.world(*SOLID_ANGLE_REFS[k]))
    omega = solid_angle(ref, rect.corners())
    assert 5e-3 < omega < 6.0
    p, pdf, wi, pdf2 = rect.sample(ref, N, seed=100 + k)
    # the density of light_sample, and area_light_pdf of the same point, are 1 / solid angle
    np.testing.assert_allclose(pdf, 1.0 / omega, rtol=PDF_RTOL)
    np.testing.assert_array_equal(pdf2, pdf)
    # the point lies on the rectangle, and the direction from the reference point meets it there
    loc = rect.local(p)
    assert np.all(np.abs(loc[:, :2]) <= 1.0 + POS_ATOL) and np.all(np.abs(loc[:, 2]) <= 1e-5)
    t = np.dot(rect.c - ref, rect.n) / (wi @ rect.n)
    hit = rect.local(ref + t[:, None] * wi)
    assert np.all(np.abs(hit[:, :2]) <= 1.0 + 1e-4)
    np.testing.assert_allclose(np.linalg.norm(wi, axis=1), 1.0, rtol=1e-6)
    # uniform in solid angle: cell counts against each cell's share of the solid angle
    edges = np.linspace(-1.0, 1.0, CELLS + 1)
    counts, _, _ = np.histogram2d(loc[:, 0], loc[:, 1], [edges, edges])
    share = np.array(
        [[solid_angle(ref, rect.corners(edges[i], edges[i + 1], edges[j], edges[j + 1])) for j in range(CELLS)] for i in range(CELLS)]
    )
    np.testing.assert_allclose(share.sum(), omega, rtol=1e-9)
    expected = N * share / omega
    chi2 = float(((counts - expected) ** 2 / expected).sum())
    assert stats.chi2.sf(chi2, CELLS * CELLS - 1) > CHI2_MIN_P, (chi2, counts, expected)


def area_density(ref, p, n, area) -> np.ndarray:
    d = p - ref
    dist2 = np.einsum("ij,ij->i", d, d)
    return dist2 / (area * (d @ n) * -1.0 / np.sqrt(dist2))


@pytest.mark.parametrize("k", range(len(AREA_REFS)))
def test_rect_light_tiny_solid_angle_samples_by_area(rect, k):
    ref = f32(rect.world(*AREA_REFS[k]))
    p, pdf, wi, pdf2 = rect.sample(ref, 2000, seed=200 + k)
    loc = rect.local(p)
    assert np.all(np.abs(loc[:, :2]) <= 1.0 + POS_ATOL)
    # uniform by area: the mean of the local coordinates is the centre
    assert np.all(np.abs(loc[:, :2].mean(0)) < 4.0 / math.sqrt(3 * len(p)))
    ref_pdf = area_density(ref, p, rect.n, rect.area)
    np.testing.assert_allclose(pdf, ref_pdf, rtol=1e-4)
    np.testing.assert_allclose(pdf2, ref_pdf, rtol=1e-4)


def test_rect_light_behind_sends_nothing(rect):
    p, pdf, wi, pdf2 = rect.sample(rect.world(0.2, 0.1, -0.5), 64, seed=3)
    assert np.all(pdf == 0.0)


def test_sheared_rectangle_samples_by_area(cl_env, tmp_path):
    """A sheared rectangle is a parallelogram: sampled by area, with the area density."""
    light = RectLight(cl_env, tmp_path, to_world(shear=0.25))
    ref = f32(light.world(0.0, 0.0, 0.5))
    p, pdf, wi, pdf2 = light.sample(ref, 2000, seed=4)
    ref_pdf = area_density(ref, p, light.n, light.area)
    np.testing.assert_allclose(pdf, ref_pdf, rtol=1e-4)
    np.testing.assert_allclose(pdf2, ref_pdf, rtol=1e-4)
