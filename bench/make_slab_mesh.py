"""Writes the meshes of the built-in `slab` scene (scenes/slab.toml) into scenes/meshes/.

    python bench/make_slab_mesh.py [--out scenes/meshes] [--grid 128] [--seed 2]

The reference scene's wavy front pane (Figure_18 meshes/plane_1.obj) is missing from the SMS
snapshot; what is known of it (from the slab's border mesh) is a heightfield
near z = 0 over x in [-1, 1], y in [0, 2], heights with standard deviation 0.03, directional slope
rms about 0.13, long wavelengths of 1-2 units, on a grid of spacing 2/256. This script makes a
stand-in with those statistics, deterministically (fixed seed, fixed formatting: the same bytes on
every run):

- slab_front.obj: the front pane, a (grid x grid)-quad heightfield z = h(x, y), h a sum of
  NUM_WAVES cosines with random directions and phases and wavelengths uniform in
  [WAVELENGTH_MIN, WAVELENGTH_MAX], shifted to mean 0 and scaled to standard deviation
  HEIGHT_STD over the vertices. Triangles wind counter-clockwise seen from +z, so their normals
  point out of the glass (+z, the floor's side). The file has no vertex normals (they would add
  a third to its size): the loader computes them area-weighted, which on this grid stays within
  MAX_NORMAL_ERROR_DEG of the analytic normal (-dh/dx, -dh/dy, 1) inside, and within
  MAX_EDGE_NORMAL_ERROR_DEG on the boundary row, where the average is one-sided (checked when
  writing).
  Texture coordinates u = (x + 1) / 2, v = y / 2 (written as 1 - v, since OBJ readers flip v).
- slab_border.obj: the four side walls from the front pane's edge down to the flat back pane at
  z = BACK_Z (the scene's second pane, a rectangle), facing outwards, so the glass is closed.
  The reference's planes_border.obj has the same role (diffuse, not a receiver).

A 128 x 128 grid (spacing 2/128, twice the reference's) keeps the file under 2 MB; the shortest
wavelength still spans 32 grid cells, so the mesh resolves the surface (the walk sees
piecewise-linear geometry with interpolated normals either way).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

# The SMS reference's slab (its slab_sms.xml scene): front heights std 0.03, back pane z = -0.290545, x in [-1, 1],
# y in [0, 2].
HEIGHT_STD = 0.03
BACK_Z = -0.290545
X_RANGE = (-1.0, 1.0)
Y_RANGE = (0.0, 2.0)
# Wavelengths of the front pane's waves (units). With a uniform band [a, b] the mean of 1/lambda^2
# is 1/(a b), so the expected directional slope rms is HEIGHT_STD * 2 pi / sqrt(2 a b) = 0.133 for
# [0.5, 2]: the reference's 0.13, with most of the height in the 1-2 unit waves.
WAVELENGTH_MIN = 0.5
WAVELENGTH_MAX = 2.0
# Enough waves that the surface looks random (no visible single wave train), few enough that
# the long wavelengths dominate as in the reference's edge profile.
NUM_WAVES = 24
# Area-weighted vertex normals of the written grid must stay this close to the analytic ones
# (degrees), else the grid is too coarse for the waves: inside (a central difference, 0.05 degrees
# at 128) and on the boundary (one-sided, about 1.2 degrees at 128; next to the dark side walls).
MAX_NORMAL_ERROR_DEG = 0.1
MAX_EDGE_NORMAL_ERROR_DEG = 2.0
DEFAULT_GRID = 128
# Of seeds 0-7 the one closest to the reference: directional slope rms 0.129 with x and y alike
# (0.120, 0.138), heights in [-0.069, 0.083] (the reference's edge: [-0.053, 0.063]).
DEFAULT_SEED = 2


def front_heightfield(grid: int, seed: int):
    """(xs, ys, h, dh/dx, dh/dy) on the (grid + 1)^2 vertex lattice, rows along y."""
    rng = np.random.default_rng(seed)
    wavelength = rng.uniform(WAVELENGTH_MIN, WAVELENGTH_MAX, NUM_WAVES)
    angle = rng.uniform(0.0, 2.0 * np.pi, NUM_WAVES)
    phase = rng.uniform(0.0, 2.0 * np.pi, NUM_WAVES)
    k = (2.0 * np.pi / wavelength)[:, None] * np.stack([np.cos(angle), np.sin(angle)], axis=1)
    xs = np.linspace(*X_RANGE, grid + 1)
    ys = np.linspace(*Y_RANGE, grid + 1)
    x, y = np.meshgrid(xs, ys)
    arg = k[:, 0, None, None] * x + k[:, 1, None, None] * y + phase[:, None, None]
    h = np.cos(arg).sum(0)
    dhdx = -(k[:, 0, None, None] * np.sin(arg)).sum(0)
    dhdy = -(k[:, 1, None, None] * np.sin(arg)).sum(0)
    scale = HEIGHT_STD / h.std()
    return xs, ys, (h - h.mean()) * scale, dhdx * scale, dhdy * scale


def _num(v: float) -> str:
    """Six decimals without trailing zeros ("0.5", "-0.984375"): a fifth smaller file."""
    t = f"{v:.6f}".rstrip("0").rstrip(".")
    return "0" if t in ("-0", "") else t


def _write(path: Path, header: str, lines: list[str]) -> None:
    path.write_text(header + "\n".join(lines) + "\n", encoding="ascii")


def grid_faces(n: int) -> np.ndarray:
    """(2 (n-1)^2, 3) zero-based triangles of an n x n vertex lattice (rows along y),
    counter-clockwise seen from +z."""
    j, i = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="ij")
    a, b = j * n + i, j * n + i + 1
    c, d = (j + 1) * n + i + 1, (j + 1) * n + i
    return np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])


def normal_error_deg(vertices: np.ndarray, faces: np.ndarray, dhdx, dhdy) -> tuple[float, float]:
    """Largest angles (inside, on the boundary) between area-weighted vertex normals (what the
    loader computes for a file without normals) and the analytic ones."""
    fn = np.cross(vertices[faces[:, 1]] - vertices[faces[:, 0]], vertices[faces[:, 2]] - vertices[faces[:, 0]])
    acc = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(acc, faces[:, k], fn)
    acc /= np.linalg.norm(acc, axis=1, keepdims=True)
    exact = np.stack([-dhdx.ravel(), -dhdy.ravel(), np.ones(dhdx.size)], -1)
    exact /= np.linalg.norm(exact, axis=1, keepdims=True)
    err = np.degrees(np.arccos(np.clip((acc * exact).sum(1), -1.0, 1.0))).reshape(dhdx.shape)
    edge = np.zeros(dhdx.shape, bool)
    edge[[0, -1], :] = edge[:, [0, -1]] = True
    return float(err[~edge].max()), float(err[edge].max())


def write_front(path: Path, xs, ys, h, dhdx, dhdy, seed: int) -> tuple[float, float]:
    """Writes the front pane; returns normal_error_deg of the written vertices."""
    n = len(xs)
    x, y = np.meshgrid(xs, ys)
    # The positions as written (6 decimals), so the check sees what a reader gets.
    verts = np.round(np.stack([x.ravel(), y.ravel(), h.ravel()], -1), 6)
    faces = grid_faces(n)
    err = normal_error_deg(verts, faces, dhdx, dhdy)
    if err[0] > MAX_NORMAL_ERROR_DEG or err[1] > MAX_EDGE_NORMAL_ERROR_DEG:
        raise SystemExit(f"grid {n - 1} too coarse: area-weighted normals are off by {err[0]:.3f} (inside), {err[1]:.3f} (edge) degrees")
    lines = [f"v {_num(a)} {_num(b)} {_num(c)}" for a, b, c in verts]
    u = (x.ravel() - X_RANGE[0]) / (X_RANGE[1] - X_RANGE[0])
    v = (y.ravel() - Y_RANGE[0]) / (Y_RANGE[1] - Y_RANGE[0])
    lines += [f"vt {_num(a)} {_num(1.0 - b)}" for a, b in zip(u, v)]
    lines += [f"f {a}/{a} {b}/{b} {c}/{c}" for a, b, c in (faces + 1).tolist()]
    _write(path, f"# causticl slab front pane: {n - 1}x{n - 1} heightfield, seed {seed}, written by bench/make_slab_mesh.py\n", lines)
    return err


def write_border(path: Path, xs, ys, h) -> None:
    n = len(xs)
    # The front pane's boundary, counter-clockwise seen from +z: y = y0 (x rising), x = x1
    # (y rising), y = y1 (x falling), x = x0 (y falling); each corner once.
    ring = [(xs[i], ys[0], h[0, i]) for i in range(n - 1)]
    ring += [(xs[-1], ys[j], h[j, -1]) for j in range(n - 1)]
    ring += [(xs[i], ys[-1], h[-1, i]) for i in range(n - 1, 0, -1)]
    ring += [(xs[0], ys[j], h[j, 0]) for j in range(n - 1, 0, -1)]
    m = len(ring)
    lines = [f"v {_num(a)} {_num(b)} {_num(c)}" for a, b, c in ring]
    lines += [f"v {_num(a)} {_num(b)} {_num(BACK_Z)}" for a, b, _ in ring]
    for i in range(m):
        top0, top1 = i + 1, (i + 1) % m + 1
        bot0, bot1 = top0 + m, top1 + m
        # Walking the boundary counter-clockwise (seen from +z), (top0, bot0, bot1) faces outwards.
        lines.append(f"f {top0} {bot0} {bot1}")
        lines.append(f"f {top0} {bot1} {top1}")
    _write(path, "# causticl slab side walls (front pane edge to the back pane), written by bench/make_slab_mesh.py\n", lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent.parent / "scenes" / "meshes"))
    ap.add_argument("--grid", type=int, default=DEFAULT_GRID)
    ap.add_argument("--seed", type=int, default=DEFAULT_SEED)
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    xs, ys, h, dhdx, dhdy = front_heightfield(args.grid, args.seed)
    err = write_front(out / "slab_front.obj", xs, ys, h, dhdx, dhdy, args.seed)
    write_border(out / "slab_border.obj", xs, ys, h)
    slope = np.sqrt(0.5 * (dhdx**2 + dhdy**2).mean())
    print(
        f"{out}: slab_front.obj ({args.grid}x{args.grid}), heights std {h.std():.4f}, range [{h.min():.4f}, {h.max():.4f}], "
        f"directional slope rms {slope:.4f} (x {np.sqrt((dhdx**2).mean()):.4f}, y {np.sqrt((dhdy**2).mean()):.4f}), "
        f"max |slope| {np.sqrt(dhdx**2 + dhdy**2).max():.4f}, thickness {-BACK_Z:.6f}, "
        f"vertex normals within {err[0]:.3f} (inside) and {err[1]:.3f} (edge) degrees of the analytic ones"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
