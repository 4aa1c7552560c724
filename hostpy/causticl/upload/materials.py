"""Scene materials -> the Material and TextureInfo arrays the kernels read (kernels/common/structs.h),
with the per-material numbers a kernel cannot derive from one shading point: plastic's diffuse
Fresnel reflectance and its specular sampling weight, which needs the mean of the whole texture;
rough plastic's transmittance table and internal reflectance (upload/microfacet_tables.py), the
tables in a buffer of their own (SceneData.bsdf_tables, Material.table).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from causticl.errors import InputError
from causticl.imageio import read_image, srgb_decode
from causticl.opencl import structs
from causticl.opencl.constants import (
    MAT_GGX,
    MAT_KIND,
    MAT_NONLINEAR,
    MAT_SAMPLE_VISIBLE,
    MAT_TABLE_RES,
    MAT_TWOSIDED,
    TEX_KIND,
)
from causticl.scene.model import Material, Scene, Texture
from causticl.upload.microfacet_tables import rough_interface_tables

# Mitsuba 3's luminance of linear sRGB (core/spectrum.h), what its bitmap texture's mean() averages.
LUMINANCE = np.array([0.212671, 0.715160, 0.072169])


def _f4(v, w: float = 0.0) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64).reshape(-1)
    return np.array([a[0], a[1], a[2], w], dtype=np.float32)


def bitmap_texels(t) -> np.ndarray:
    """(H, W, 3) linear float32 texels of a bitmap texture: its `data`, else its file (sRGB
    decoded unless raw), read here, once per upload."""
    if t.data is not None:
        return np.asarray(t.data, dtype=np.float32)
    if not t.filename:
        raise InputError("a bitmap texture has neither data nor a file name")
    rgb = read_image(t.filename).astype(np.float64)
    if not t.raw:
        rgb = srgb_decode(rgb)
    if not np.all((rgb >= 0.0) & (rgb <= 1.0)):  # NaN included
        raise InputError(f"texture {t.filename}: a reflectance texture's values must lie within 0..1 (found {np.nanmin(rgb):g}..{np.nanmax(rgb):g} or non-finite values)")
    return rgb.astype(np.float32)


@dataclass
class TexturePack:
    infos: np.ndarray
    texels: np.ndarray
    index: dict[int, int] = field(default_factory=dict)  # material -> its TextureInfo
    mean: dict[int, float] = field(default_factory=dict)  # material -> Mitsuba's Texture::mean()


def texture_mean(t: Texture, texels: np.ndarray | None = None) -> float:
    """Mitsuba 3's Texture::mean() in scalar_rgb: a colour's channel mean, a bitmap's mean
    luminance, a checkerboard's mean of its two colours' means; causticl's tiles weigh their
    two colours by area."""
    if t.kind == "constant":
        return float(np.mean(t.value))
    if t.kind == "checker":
        return 0.5 * (float(np.mean(t.color0)) + float(np.mean(t.color1)))
    if t.kind == "tiles":
        inner = (1.0 - t.grout) ** 2
        return inner * float(np.mean(t.color0)) + (1.0 - inner) * float(np.mean(t.color1))
    data = bitmap_texels(t) if texels is None else texels
    return float(np.mean(data.reshape(-1, data.shape[-1])[:, :3].astype(np.float64) @ LUMINANCE))


def fresnel_diffuse_reflectance(eta: float) -> float:
    """Mitsuba 3's fit of the Fresnel reflectance averaged over the cosine-weighted hemisphere
    (render/fresnel.h): Egan and Hilgeman's below eta = 1, d'Eon and Irving's above."""
    if eta < 1.0:
        return 0.0636 / eta + eta * (eta * -1.4399 + 0.7099) + 0.6681
    x = 1.0 / eta
    return 0.919317 + x * (-3.4793 + x * (6.75335 + x * (-7.80989 + x * (4.98554 + x * -1.36881))))


def plastic_constants(m: Material, diffuse_mean: float) -> tuple[float, float, float]:
    """(eta, fdr_int or the internal reflectance, specular sampling weight) of a plastic or a
    rough plastic, as Mitsuba computes them when their parameters change: the weight steers
    samples by the lobes' mean tints. The smooth coating's reflectance from inside is Mitsuba's
    fit; the rough one's comes from the microfacet integral."""
    eta = m.int_ior / m.ext_ior
    s_mean = float(np.mean(m.specular_reflectance))
    total = diffuse_mean + s_mean
    weight = s_mean / total if total > 0.0 else 0.5  # neither lobe reflects: any choice is black
    if m.kind == "roughplastic":
        return eta, rough_interface_tables(m.distribution, m.alpha_u, eta)[1], weight
    return eta, fresnel_diffuse_reflectance(1.0 / eta), weight


def bsdf_tables(scene: Scene) -> tuple[np.ndarray, dict[int, int]]:
    """The BSDF table buffer (float32, MAT_TABLE_RES entries per rough plastic: its external
    transmittance at cos = 0 .. 1) and each such material's first entry."""
    index: dict[int, int] = {}
    rows = []
    for i, m in enumerate(scene.materials):
        if m.kind == "roughplastic":
            index[i] = len(rows) * MAT_TABLE_RES
            rows.append(rough_interface_tables(m.distribution, m.alpha_u, m.int_ior / m.ext_ior)[0])
    values = np.concatenate(rows).astype(np.float32) if rows else np.zeros(1, np.float32)
    return values, index


def texture_arrays(scene: Scene) -> TexturePack:
    infos, texels = [], []
    pack = TexturePack(np.zeros(0), np.zeros(0))
    offset = 0
    for mi, mat in enumerate(scene.materials):
        t = mat.reflectance
        if not mat.has_base_color or t.kind == "constant":
            continue
        rec = structs.zeros("TextureInfo", 1)[0]
        rec["kind"] = TEX_KIND[t.kind]
        rec["color0"], rec["color1"] = _f4(t.color0), _f4(t.color1)
        uvm = np.asarray(t.uv_transform, dtype=np.float64)
        rec["uv_row0"], rec["uv_row1"] = _f4(uvm[0]), _f4(uvm[1])
        rec["tiles"], rec["grout"] = t.tiles, t.grout
        rec["nearest"] = 1 if t.filter == "nearest" else 0
        data = None
        if t.kind == "bitmap":
            data = bitmap_texels(t)
            h, w = data.shape[:2]
            px = np.zeros((h * w, 4), np.float32)
            px[:, :3] = data.reshape(h * w, -1)[:, :3]
            rec["width"], rec["height"], rec["offset"] = w, h, offset
            texels.append(px)
            offset += h * w
        if mat.is_plastic:
            pack.mean[mi] = texture_mean(t, data)
        pack.index[mi] = len(infos)
        infos.append(rec)
    pack.infos = np.array(infos, dtype=structs.DTYPES["TextureInfo"])
    pack.texels = np.concatenate(texels) if texels else np.zeros((1, 4), np.float32)
    return pack


def material_array(scene: Scene, textures: TexturePack | None, nm_index: dict[int, int], table_index: dict[int, int] | None = None) -> np.ndarray:
    """textures: the scene's TexturePack when HAS_TEXTURES is on, else None; table_index: each
    rough plastic's first entry in bsdf_tables' buffer (when HAS_ROUGHPLASTIC is on)."""
    out = structs.zeros("Material", len(scene.materials))
    tex_index = textures.index if textures is not None else {}
    for i, m in enumerate(scene.materials):
        r = out[i]
        r["kind"] = MAT_KIND[m.kind]
        flags = 0
        if m.twosided:
            flags |= MAT_TWOSIDED
        if m.distribution == "ggx":
            flags |= MAT_GGX
        if m.sample_visible:
            flags |= MAT_SAMPLE_VISIBLE
        if m.is_plastic and m.nonlinear:
            flags |= MAT_NONLINEAR
        r["flags"] = flags
        r["texture"] = tex_index.get(i, -1)
        r["normalmap"] = nm_index.get(i, -1)
        r["table"] = (table_index or {}).get(i, -1)
        if m.has_base_color:
            r["color"] = _f4(m.reflectance.value if m.reflectance.kind == "constant" else [0.5, 0.5, 0.5])
        else:
            r["color"] = _f4(m.specular_reflectance)
            r["color2"] = _f4(m.specular_transmittance)
        if m.is_conductor:
            r["eta"], r["k"] = _f4(m.eta), _f4(m.k)
        if m.has_transmittance:
            r["eta"] = _f4([m.int_ior / m.ext_ior] * 3)
        if m.is_plastic:
            r["color2"] = _f4(m.specular_reflectance)
            # A texture left out of the upload (its material is on no shape) leaves the 0.5 above.
            mean = texture_mean(m.reflectance) if m.reflectance.kind == "constant" else textures.mean.get(i, 0.5) if textures else 0.5
            eta, fdr_int, weight = plastic_constants(m, mean)
            r["eta"] = _f4([eta, fdr_int, weight])
        r["alpha_u"], r["alpha_v"] = m.alpha_u, m.alpha_v
    return out
