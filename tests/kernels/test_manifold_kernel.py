"""The OpenCL manifold walk against the float64 reference (tests/manifold_ref.py) and against
closed-form solutions."""

import manifold_ref as ref
import manifold_scenes as ms
import numpy as np
import pytest

from causticl import manifold

# float32 kernel vs float64 reference: relative agreement of the constraint and its Jacobian.
REL_TOL = 1e-4


def _random_dirs(rng, n, up):
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return np.where((d @ up)[:, None] < 0, -d, d)


def _configs_plane(rng, n, below=False):
    x0 = np.c_[rng.uniform(-3, 3, n), rng.uniform(-3, 3, n), rng.uniform(1, 4, n)]
    xl = np.c_[rng.uniform(-6, 6, n), rng.uniform(-6, 6, n), rng.uniform(2, 8, n) * (-1 if below else 1)]
    v = np.c_[rng.uniform(-1.8, 1.8, n), rng.uniform(-1.8, 1.8, n), np.zeros(n)]
    return x0, xl, v[:, None, :]


def _reference_blocks(shapes, x0, xl, verts, kind):
    Cs, Bs, As, Ns = [], [], [], []
    for i in range(len(x0)):
        chain, prev = [], x0[i]
        for j, p in enumerate(verts[i]):
            shape = shapes[0] if len(shapes) == 1 else shapes[j]
            wi = (prev - p) / np.linalg.norm(prev - p)
            chain.append(shape.vertex(p, wi=wi))
            prev = p
        C, blocks, _ = ref.constraint(chain, x0[i], xl[i], kind=kind)
        Cs.append(C)
        As.append(blocks["A"])
        Bs.append(blocks["B"])
        Ns.append(blocks["C"])
    return np.array(Cs), np.array(As), np.array(Bs), np.array(Ns)


def _assert_close(kernel, reference, what):
    scale = np.abs(reference).max(axis=tuple(range(1, reference.ndim)), keepdims=True)
    err = np.abs(kernel - reference) / np.maximum(scale, 1e-3)
    assert np.nanmax(err) < REL_TOL, f"{what}: max relative error {np.nanmax(err):.2e}"


def _compare(sc, shapes, x0, xl, verts, kind):
    out = manifold.evaluate(sc, x0, xl, verts, constraint=kind)
    ok = out["error"] == 0
    assert ok.mean() > 0.95, np.bincount(out["error"])
    C, A, B, N = _reference_blocks(shapes, x0[ok], xl[ok], verts[ok], kind)
    _assert_close(out["C"][ok], C, "C")
    _assert_close(out["B"][ok], B, "B")
    if verts.shape[1] > 1:
        _assert_close(out["A"][ok][:, 1:], A[:, 1:], "A")
        _assert_close(out["N"][ok][:, :-1], N[:, :-1], "N")


@pytest.mark.parametrize("kind", ["angle", "halfvector"])
def test_constraint_plane_mirror(kind, rng):
    sc, shapes = ms.mirror_plane()
    _compare(sc, shapes, *_configs_plane(rng, 200), kind)


@pytest.mark.parametrize("kind", ["angle", "halfvector"])
def test_constraint_plane_refraction(kind, rng):
    sc, shapes = ms.glass_plane()
    _compare(sc, shapes, *_configs_plane(rng, 200, below=True), kind)


@pytest.mark.parametrize("kind", ["angle", "halfvector"])
@pytest.mark.parametrize("material", ["conductor", "dielectric"])
def test_constraint_sphere(material, kind, rng):
    sc, shapes = ms.sphere(material)
    c, r = shapes[0].c, shapes[0].r
    n = 200
    x0 = c + _random_dirs(rng, n, np.array([0, 0, 1.0])) * rng.uniform(3, 6, (n, 1))
    # a vertex on the hemisphere facing x0, away from its rim (grazing is another test's job)
    d = (x0 - c) / np.linalg.norm(x0 - c, axis=1, keepdims=True)
    t = _random_dirs(rng, n, np.array([0, 0, 1.0]))
    q = d + 0.6 * (t - d * (t * d).sum(1, keepdims=True))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    v = (c + r * q)[:, None, :]
    if material == "conductor":
        xl = c + _random_dirs(rng, n, np.array([0, 0, 1.0])) * 8
    else:
        xl = c - d * 8 + rng.normal(size=(n, 3))
    _compare(sc, shapes, x0, xl, v, kind)


def test_constraint_ring_inside(rng):
    sc, shapes = ms.ring()
    n = 200
    ang = rng.uniform(0, 2 * np.pi, n)
    rad = rng.uniform(0, 7, n)
    x0 = np.c_[rad * np.cos(ang), np.zeros(n), rad * np.sin(ang)]
    phi = ang + np.pi + rng.uniform(-1.0, 1.0, n)
    v = np.c_[10 * np.cos(phi), rng.uniform(0.5, 3.5, n), 10 * np.sin(phi)][:, None, :]
    xl = np.tile([-11.982, 10, 8.05], (n, 1)) + rng.normal(size=(n, 3))
    _compare(sc, shapes, x0, xl, v, "angle")


def test_constraint_normalmapped_plane(rng):
    sc, shapes = ms.normalmapped_plane()
    x0, xl, v = _configs_plane(rng, 200)
    # Keep vertices away from texel boundaries, where the bilinear derivative jumps.
    res = 64
    uv = (v[:, 0, :2] / 2.0 + 1.0) / 2.0
    uv = (np.floor(uv * res - 0.5) + 0.5 + rng.uniform(0.2, 0.8, uv.shape)) / res
    v[:, 0, :2] = (uv * 2.0 - 1.0) * 2.0
    _compare(sc, shapes, x0, xl, v, "angle")


def test_constraint_slab_chain(rng):
    sc, shapes = ms.slab()
    n = 150
    x0 = np.c_[rng.uniform(-1, 1, n), rng.uniform(-1, 1, n), rng.uniform(1, 3, n)]
    v1 = np.c_[rng.uniform(-1, 1, n), rng.uniform(-1, 1, n), np.zeros(n)]
    v2 = v1 + np.c_[rng.uniform(-0.2, 0.2, n), rng.uniform(-0.2, 0.2, n), np.full(n, -0.3)]
    xl = np.c_[rng.uniform(-2, 2, n), rng.uniform(-2, 2, n), rng.uniform(-4, -2, n)]
    _compare(sc, shapes, x0, xl, np.stack([v1, v2], 1), "angle")


def test_walk_plane_mirror_closed_form(rng):
    sc, shapes = ms.mirror_plane()
    n = 256
    x0 = np.c_[rng.uniform(-1, 1, n), rng.uniform(-1, 1, n), rng.uniform(1, 3, n)]
    xl = np.c_[rng.uniform(-1, 1, n), rng.uniform(-1, 1, n), rng.uniform(1, 3, n)]
    u = rng.random((n, 2))
    out = manifold.solve(sc, x0, xl, u)
    exact = np.array([ref.mirror_point_plane(a, b, np.zeros(3), np.array([0, 0, 1.0])) for a, b in zip(x0, xl)])
    # Seeds near the mirror's edge can step off it and exhaust the budget; the reference walk
    # fails on the same seeds in the same way.
    assert out["converged"].mean() > 0.97
    r = ref.solve(shapes, x0, xl, u, 0)
    assert (r["converged"] == out["converged"]).mean() > 0.98
    err = np.linalg.norm(out["vertices"][:, 0] - exact, axis=1)[out["converged"]]
    assert err.max() < 1e-4 * 4.0  # scene scale: the 4-unit mirror
    assert out["iterations"][out["converged"]].mean() < 6


def test_walk_refracting_interface_closed_form(rng):
    sc, shapes = ms.glass_plane()
    n = 256
    x0 = np.c_[rng.uniform(-1, 1, n), rng.uniform(-1, 1, n), rng.uniform(1, 3, n)]
    xl = np.c_[rng.uniform(-1, 1, n), rng.uniform(-1, 1, n), -rng.uniform(1, 3, n)]
    u = rng.random((n, 2))
    out = manifold.solve(sc, x0, xl, u)
    exact = np.array([ref.layered_path(a, b, np.array([0, 0, 1.0]), [0.0], [1.0, 1.5])[0] for a, b in zip(x0, xl)])
    assert out["converged"].mean() > 0.97
    r = ref.solve(shapes, x0, xl, u, 0)
    assert (r["converged"] == out["converged"]).mean() > 0.98
    err = np.linalg.norm(out["vertices"][:, 0] - exact, axis=1)[out["converged"]]
    assert err.max() < 1e-4 * 6.0
    assert out["iterations"][out["converged"]].mean() < 6


def test_ring_three_solutions(rng):
    """From receiver (4.218, 0, -3.074) and light point (-11.982, 10, 8.05), M = 64
    trials find the three solutions near the listed points."""
    sc, _ = ms.ring()
    m = 64
    x0 = np.tile([4.218, 0, -3.074], (m, 1))
    xl = np.tile([-11.982, 10, 8.05], (m, 1))
    out = manifold.solve(sc, x0, xl, rng.random((m, 2)))
    found = out["vertices"][out["converged"], 0]
    expected = np.array([[9.476, 2.711, 3.194], [0.731, 2.595, -9.973], [7.808, 1.641, -6.248]])
    dist = np.linalg.norm(found[:, None, :] - expected[None], axis=2)
    assert np.all(dist.min(axis=0) < 1e-2), dist.min(axis=0)
    assert np.all(dist.min(axis=1) < 1e-2), "a converged walk found a fourth solution"


def test_stall_rule_leaves_regular_roots_alone(rng):
    """Near a regular root Newton's residual falls at every step, so from starts near the solution
    (as reuse's walks from records start) even the strictest stall rule, one iteration without a
    new low, keeps every walk on the mirror's closed-form solution."""
    sc, _ = ms.mirror_plane()
    n = 256
    x0 = np.c_[rng.uniform(-1, 1, n), rng.uniform(-1, 1, n), rng.uniform(1, 3, n)]
    xl = np.c_[rng.uniform(-1, 1, n), rng.uniform(-1, 1, n), rng.uniform(1, 3, n)]
    exact = np.array([ref.mirror_point_plane(a, b, np.zeros(3), np.array([0, 0, 1.0])) for a, b in zip(x0, xl)])
    start = exact + np.c_[rng.uniform(-0.05, 0.05, (n, 2)), np.zeros(n)]
    out = manifold.solve(sc, x0, xl, start[:, None, :], stall_steps=1)
    assert out["converged"].all(), np.bincount(out["failure"])
    err = np.linalg.norm(out["vertices"][:, 0] - exact, axis=1)
    assert err.max() < 1e-4 * 4.0  # scene scale: the 4-unit mirror


def test_stalled_walks_stop_early_and_converged_ones_are_unchanged(rng):
    """On a bumpy normal map many walks from random starts wander without converging. With a
    stall rule of s iterations each of them stops (as no_progress) once s iterations in a row
    brought no new lowest residual, long before the budget; a walk that converges is the same
    walk with or without the rule (the rule only ends walks), so it reaches the same vertex."""
    sc, _ = ms.normalmapped_plane(slope_std=0.3)
    n = 512
    x0 = np.c_[rng.uniform(-1, 1, n), rng.uniform(-1, 1, n), rng.uniform(1, 3, n)]
    xl = np.c_[rng.uniform(-1, 1, n), rng.uniform(-1, 1, n), rng.uniform(1, 3, n)]
    u = rng.random((n, 2))
    budget, stall = 40, 2
    free = manifold.solve(sc, x0, xl, u, max_iterations=budget)
    held = manifold.solve(sc, x0, xl, u, max_iterations=budget, stall_steps=stall)
    wandered = free["failure"] == manifold.CAUSES.index("budget")
    stopped = held["failure"] == manifold.CAUSES.index("no_progress")
    assert wandered.sum() > 10, "no wandering walk to stop"
    assert stopped[wandered].mean() > 0.9
    assert held["iterations"][stopped].mean() < budget / 4
    both = held["converged"]
    assert np.all(free["converged"][both])
    assert np.array_equal(free["iterations"][both], held["iterations"][both])
    np.testing.assert_array_equal(free["vertices"][both, 0], held["vertices"][both, 0])
