"""Design section 4, "leave out what a scene does not need": per built-in scene and method the
feature set is what the scene needs (written out by hand below from the scene files), the
assembled program carries no code of an absent feature, buffers of absent features are not
allocated, and the build cache, `causticl warm` and `render --verbose` do what they say."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import types
from pathlib import Path

import numpy as np
import pytest

from causticl.commands.cli import main as cli_main
from causticl.opencl import cache, kernelsrc, program, structs
from causticl.rendering import engine
from causticl.scene import load_scene, scenes
from causticl.upload import scenegpu
from causticl.scene.checks import METHODS
from causticl.upload.features import derive_features

REPO = Path(__file__).resolve().parents[2]
SIDE = 8  # tiny images: 64 pixels, one work-group

# ---- what each built-in scene needs, read off its file (shapes, BSDFs, textures, normal maps,
# emitters) -------------------------------------------------------------------------------------
AREA = {"HAS_AREA_LIGHT"}
SCENE_CONTENT = {
    # Cornell box: diffuse rectangles and a diffuse sphere, an area light; nothing specular.
    "box": {"HAS_RECTANGLE", "HAS_SPHERE", "HAS_DIFFUSE"} | AREA,
    # smooth dielectric sphere on a diffuse floor
    "glass-sphere": {"HAS_RECTANGLE", "HAS_SPHERE", "HAS_DIFFUSE", "HAS_DIELECTRIC"} | AREA,
    # twosided gold cylinder (conductor) on a diffuse floor
    "gold-ring": {"HAS_RECTANGLE", "HAS_CYLINDER", "HAS_DIFFUSE", "HAS_CONDUCTOR"} | AREA,
    "rough-plane": {"HAS_RECTANGLE", "HAS_DIFFUSE", "HAS_ROUGHCONDUCTOR"} | AREA,
    "ring": {"HAS_RECTANGLE", "HAS_CYLINDER", "HAS_DIFFUSE", "HAS_CONDUCTOR"} | AREA,
    "ring-normalmapped": {"HAS_RECTANGLE", "HAS_CYLINDER", "HAS_DIFFUSE", "HAS_CONDUCTOR", "HAS_NORMALMAP"} | AREA,
    # normal-mapped gold plane over a procedural-tiles floor
    "plane": {"HAS_RECTANGLE", "HAS_DIFFUSE", "HAS_CONDUCTOR", "HAS_TEXTURES", "HAS_NORMALMAP"} | AREA,
    "plane-rough": {"HAS_RECTANGLE", "HAS_DIFFUSE", "HAS_ROUGHCONDUCTOR", "HAS_TEXTURES", "HAS_NORMALMAP"} | AREA,
    "moving-light": {"HAS_RECTANGLE", "HAS_DIFFUSE", "HAS_CONDUCTOR", "HAS_TEXTURES", "HAS_NORMALMAP"} | AREA,
    "deforming": {"HAS_RECTANGLE", "HAS_DIFFUSE", "HAS_CONDUCTOR", "HAS_TEXTURES", "HAS_NORMALMAP"} | AREA,
    # normal-mapped glass sphere on a tiles floor
    "sphere": {"HAS_RECTANGLE", "HAS_SPHERE", "HAS_DIFFUSE", "HAS_DIELECTRIC", "HAS_TEXTURES", "HAS_NORMALMAP"} | AREA,
    # OBJ meshes (glass front, diffuse border), a glass back rectangle, a wood-tiles floor
    "slab": {"HAS_TRIANGLES", "HAS_RECTANGLE", "HAS_DIFFUSE", "HAS_DIELECTRIC", "HAS_TEXTURES"} | AREA,
}
# Longest specular chain: sms.max_chain where the file sets it, else a closed dielectric counts
# two vertices and a conductor one; the box has no caster at all.
SCENE_CHAIN = {
    "box": 0, "glass-sphere": 2, "gold-ring": 1, "rough-plane": 1, "ring": 1, "ring-normalmapped": 1, "plane": 1,
    "plane-rough": 1, "moving-light": 1, "deforming": 1, "sphere": 1, "slab": 2,
}
METHOD_SWITCHES = {"pt": {}, "sms": {}, "sms-unbiased": {"SMS_UNBIASED": 1}, "mnee": {"MNEE": 1}, "reuse": {"REUSE": 1}}

ALL_CONTENT = {
    "HAS_TRIANGLES", "HAS_RECTANGLE", "HAS_DISK", "HAS_SPHERE", "HAS_CYLINDER", "HAS_DIFFUSE", "HAS_CONDUCTOR",
    "HAS_ROUGHCONDUCTOR", "HAS_DIELECTRIC", "HAS_ROUGHDIELECTRIC", "HAS_PLASTIC", "HAS_THINDIELECTRIC", "HAS_ROUGHPLASTIC", "HAS_TEXTURES",
    "HAS_NORMALMAP", "HAS_BUMPMAP", "HAS_AREA_LIGHT", "HAS_POINT_LIGHT", "HAS_SPOT_LIGHT", "HAS_DIRECTIONAL_LIGHT", "HAS_ENV_LIGHT",
    "HAS_ENVMAP",
}


def test_scene_switches_list_every_content_switch():
    # bench/specialization.py builds its everything-on program from this list.
    from causticl.upload.features import SCENE_SWITCHES

    assert sorted(SCENE_SWITCHES) == sorted(ALL_CONTENT)


def expected_defines(name: str, method: str) -> dict:
    d = dict.fromkeys(SCENE_CONTENT[name], 1)
    chain = SCENE_CHAIN[name]
    if method != "pt" and chain > 0:
        d.update({"SMS": 1, "MAX_CHAIN": chain}, **METHOD_SWITCHES[method])
    return d


def any_of(*names):
    return lambda d: any(n in d for n in names)


def sms_only(pred=lambda d: True):
    return lambda d: "SMS" in d and pred(d)


# (when the code must be there, pattern): the pattern must match the assembled source exactly
# when the predicate holds for the program's defines. Markers are names of functions, kernels,
# structs and buffers that exist only for their feature (comments are stripped by assembly).
MARKERS = [
    (any_of("HAS_TRIANGLES"), r"\btri_packet_\w+\s*\(|\bsample_mesh\b|\btri_vidx\b|\bvert_pos\b|\bcdf_search\b"),
    (any_of("HAS_RECTANGLE"), r"\brectangle_intersect\b"),
    (any_of("HAS_DISK"), r"\bdisk_intersect\b|\bsquare_to_uniform_disk_concentric\b"),
    (any_of("HAS_SPHERE"), r"\bsphere_intersect\b"),
    (any_of("HAS_CYLINDER"), r"\bcylinder_intersect\b"),
    (any_of("HAS_SPHERE", "HAS_CYLINDER"), r"\bquadric_roots\b"),
    (any_of("HAS_RECTANGLE", "HAS_DISK"), r"\bplanar_hit\b"),
    (any_of("HAS_DIFFUSE"), r"\bdiffuse_(sample|eval|pdf)\b"),
    (any_of("HAS_CONDUCTOR"), r"\bconductor_sample\b"),
    (any_of("HAS_ROUGHCONDUCTOR"), r"\broughconductor_\w+\s*\("),
    (any_of("HAS_CONDUCTOR", "HAS_ROUGHCONDUCTOR"), r"\b\w*conductor\w*\s*\("),
    (any_of("HAS_DIELECTRIC"), r"\bdielectric_sample\b"),
    (any_of("HAS_ROUGHDIELECTRIC"), r"\broughdielectric_\w+\s*\("),
    (any_of("HAS_PLASTIC"), r"\bplastic_(sample|eval|pdf)\b"),
    (any_of("HAS_THINDIELECTRIC"), r"\bthindielectric_(sample|reflectance)\b"),
    (any_of("HAS_ROUGHPLASTIC"), r"\broughplastic_\w+\s*\(|\bbsdf_tables\b"),
    # no function with "dielectric" in its name (Fresnel, sampling, ...) without glass, a thin
    # pane or a plastic's coating
    (any_of("HAS_DIELECTRIC", "HAS_ROUGHDIELECTRIC", "HAS_PLASTIC", "HAS_THINDIELECTRIC", "HAS_ROUGHPLASTIC"), r"\b\w*dielectric\w*\s*\("),
    (any_of("HAS_ROUGHCONDUCTOR", "HAS_ROUGHDIELECTRIC", "HAS_ROUGHPLASTIC"), r"\bmf_\w+\s*\(|\bMicrofacet\b"),
    (any_of("HAS_TEXTURES"), r"\btex_eval\b|\bTextureData\b|\btex_infos\b"),
    (any_of("HAS_NORMALMAP"), r"\bnm_\w+"),
    # Mitsuba's bumpmap: the height's gradient, the tilted frame and its weight
    (any_of("HAS_BUMPMAP"), r"\btex_grad_x\b|\bbump_(frame|weight)\b"),
    (any_of("HAS_AREA_LIGHT"), r"\barea_light_pdf\b|case LIGHT_AREA\b|\bskip_area_emitters\b"),
    (any_of("HAS_POINT_LIGHT"), r"case LIGHT_POINT\b|kind == LIGHT_POINT\b"),
    (any_of("HAS_SPOT_LIGHT"), r"\bspot_falloff\b|case LIGHT_SPOT\b|kind == LIGHT_SPOT\b"),
    (any_of("HAS_DIRECTIONAL_LIGHT"), r"case LIGHT_DIRECTIONAL\b"),
    (any_of("HAS_ENV_LIGHT", "HAS_ENVMAP"), r"->env_light\b|\benv_light_eval\b"),
    (any_of("HAS_ENV_LIGHT"), r"case LIGHT_CONSTANT\b"),
    (any_of("HAS_ENVMAP"), r"\benvmap_\w+\s*\(|\bEnvMapData\b|\benv_(info|texels|tables)\b|case LIGHT_ENVMAP\b"),
    (any_of("CAUSTICS_LAYER"), r"\bout_caustic\b|\bcaustic_state\b"),
    # the SMS machinery: requests, the walk's vertex type, every sms_* function
    (any_of("SMS"), r"\bSMSRequest\b|\bMVertex\b|\bsms_\w+\s*\(|\bwrite_sms_request\b"),
    (sms_only(lambda d: "REUSE" not in d), r"__kernel void sms_pass\b"),
    (sms_only(lambda d: "REUSE" not in d and "SMS_UNBIASED" not in d), r"\bestimate_biased\b"),
    (any_of("SMS_UNBIASED"), r"\bestimate_unbiased\b"),
    (any_of("MNEE"), r"\bmnee_direction\b"),
    # what the geometry clamp removed goes to a layer only with the caustics layer
    (sms_only(any_of("CAUSTICS_LAYER")), r"\bout_clamped\b"),
    # render.outliers=reweight's cascade buffers
    (sms_only(any_of("OUTLIER_CASCADES")), r"\bcascade_splat\b|\bout_cascades\b"),
    # sample records exist only where samples are reused
    (any_of("REUSE"), r"__kernel void reuse_(record|pass)\b|\brec_pack\b|\bREUSE_SCRATCH\b"),
    # the previous frame's records are read only by a temporal sequence's program
    (any_of("TEMPORAL"), r"\bprev_pool\["),
    (sms_only(any_of("HAS_NORMALMAP")), r"\bnm_moments\b"),
    (sms_only(any_of("HAS_ROUGHCONDUCTOR", "HAS_ROUGHDIELECTRIC")), r"\bglossy_vertex_weight\b"),
    (any_of("WALK_FP64"), r"#define REAL_DOUBLE\b"),
]


@pytest.fixture(scope="module")
def loaded():
    return {name: load_scene(name, width=SIDE, height=SIDE) for name in SCENE_CONTENT}


def assembled(scene, features, device) -> str:
    """The program source exactly as program.build assembles it for a render."""
    cls = engine.integrator_class(features.method, features)
    defines = {**program.device_defines(device), **features.defines}
    gen = {"generated/scene_args.h": scenegpu.scene_args_header(features)}
    return kernelsrc.assemble(cls.entries, defines, generated=gen).source


def check_markers(source: str, defines: dict) -> list[str]:
    wrong = []
    for pred, pattern in MARKERS:
        want, found = pred(defines), re.search(pattern, source) is not None
        if want != found:
            wrong.append(f"{'missing' if want else 'present'}: {pattern}")
    return wrong


def test_every_builtin_scene_has_a_hand_written_expectation():
    assert set(scenes()) == set(SCENE_CONTENT)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("name", sorted(SCENE_CONTENT))
def test_feature_set_and_program_source(name, method, loaded, cl_device):
    scene = loaded[name]
    features = derive_features(scene, method)
    assert features.defines == expected_defines(name, method)
    src = assembled(scene, features, cl_device)
    assert check_markers(src, features.defines) == []
    # the walk's arrays are sized by this scene's longest chain, not by the limit
    if features.has("SMS"):
        assert features.max_chain == SCENE_CHAIN[name]


def test_markers_appear_when_their_feature_is_on(loaded, cl_device):
    """Programs with every switch on (per method) hold every marker, so the absence checks above
    are checks that can fail."""
    scene = loaded["glass-sphere"]
    seen = set()
    for method in METHODS:
        base = derive_features(scene, method, caustics_layer=True, walk_fp64=True, temporal=True)
        features = type(base)(method, {**base.defines, **dict.fromkeys(ALL_CONTENT, 1), "OUTLIER_CASCADES": 8})
        src = assembled(scene, features, cl_device)
        assert check_markers(src, features.defines) == [], method
        seen |= {p for pred, p in MARKERS if pred(features.defines)}
    assert seen == {p for _, p in MARKERS}


def test_outlier_cascades_come_from_the_scene(loaded):
    scene = load_scene("ring", width=SIDE, height=SIDE, **{"render.outliers": "reweight"})
    for method in METHODS:
        d = derive_features(scene, method).defines
        assert d.get("OUTLIER_CASCADES") == (8 if method != "pt" else None), method
    assert "OUTLIER_CASCADES" not in derive_features(loaded["ring"], "sms").defines


def test_build_takes_defines_from_features_only(loaded, cl_env):
    """program.build's -D options are derive_features' switches plus the device's, nothing else,
    and BuiltProgram.source is the assembly the source checks above look at."""
    device, ctx, _ = cl_env
    scene = loaded["ring"]
    features, cls, built = engine.build_program(scene, "sms", device, ctx)
    want = {**program.device_defines(device), **derive_features(scene, "sms").defines}
    assert built.options == ["-cl-std=CL1.2"] + [f"-D{k}={v}" for k, v in sorted(want.items())]
    assert set(program.device_defines(device)) <= {"LOCAL_SIZE", "CAUSTICL_POCL", "CAUSTICL_HAS_FP64", "CAUSTICL_X86_AVX"}
    assert built.source == assembled(scene, features, device)


# scene buffer names -> when they must be allocated
SCENE_BUFFER_FEATURE = {
    r"^(tri_vidx|vert_pos|vert_n|vert_uv|shape_tris|shape_tri_cdf)$": any_of("HAS_TRIANGLES"),
    r"^tex_(infos|texels)$": any_of("HAS_TEXTURES"),
    r"^nm_(infos|texels)$": any_of("HAS_NORMALMAP"),
    r"^nm_moments$": sms_only(any_of("HAS_NORMALMAP")),  # only the two-stage walk reads them
    r"^env_(info|texels|tables)$": any_of("HAS_ENVMAP"),
    r"^bsdf_tables$": any_of("HAS_ROUGHPLASTIC"),
}


@pytest.mark.parametrize("name", sorted(SCENE_CONTENT))
def test_buffers_only_for_present_features(name, loaded):
    scene = loaded[name]
    maps: dict = {}
    for method in METHODS:
        features = derive_features(scene, method)
        host = scenegpu.host_scene(scene, features, normalmap_cache=maps)
        scene_names = [n for n, _ in scenegpu.memory_plan(host, types.SimpleNamespace(nbytes=0), features)]
        for pattern, needed in SCENE_BUFFER_FEATURE.items():
            assert any(re.search(pattern, n) for n in scene_names) == needed(features.defines), (method, pattern, scene_names)
        pass_names = [n for n, _ in engine.integrator_class(method, features).pass_plan(scene, features)]
        groups = {n.split(".")[0] for n in pass_names}
        sms = features.has("SMS")
        assert groups == {"pass"} | ({"sms"} if sms else set()) | ({"reuse"} if method == "reuse" and sms else set())
        assert ("pass.caustic" in pass_names) is False  # no caustics layer asked for
        assert not any(n in pass_names for n in ("pass.clamped", "pass.cascades"))


ENVMAP_SCENE = """<scene version="3.0.0">
    <sensor type="perspective"><film type="hdrfilm"><integer name="width" value="8"/><integer name="height" value="8"/></film></sensor>
    <shape type="sphere"><bsdf type="dielectric"/></shape>
    <shape type="rectangle"><transform name="to_world"><translate z="-2"/></transform></shape>
    <emitter type="envmap"><string name="filename" value="sky.exr"/></emitter>
</scene>"""


def test_envmap_switch_code_and_buffers(tmp_path, cl_device):
    """An envmap scene's programs (pt and an SMS method) carry the envmap's code and buffers, and
    only its: the built-in scenes above, which have none, lack both."""
    from causticl.imageio import write_image

    write_image(tmp_path / "sky.exr", np.ones((4, 8, 3), np.float32))
    (tmp_path / "env.xml").write_text(ENVMAP_SCENE)
    scene = load_scene(tmp_path / "env.xml")
    for method in ("pt", "sms"):
        features = derive_features(scene, method)
        want = {"HAS_SPHERE", "HAS_RECTANGLE", "HAS_DIFFUSE", "HAS_DIELECTRIC", "HAS_ENVMAP"}
        assert set(features.defines) - {"SMS", "MAX_CHAIN"} == want, method
        assert check_markers(assembled(scene, features, cl_device), features.defines) == [], method
        host = scenegpu.host_scene(scene, features)
        names = [n for n, _ in scenegpu.memory_plan(host, types.SimpleNamespace(nbytes=0), features)]
        assert {"env_info", "env_texels", "env_tables"} <= set(names)


def test_device_bytes_grow_with_the_method(tmp_path):
    """Same scene: the path tracer allocates least, SMS adds its requests, reuse its records."""
    scene = load_scene("ring", width=SIDE, height=SIDE)
    stats = {}
    for method in ("pt", "sms", "reuse"):
        r = engine.render(scene, method=method, spp=1, device="cpu", progress=False, log=lambda m: None)
        stats[method] = r.stats
        assert r.stats["features"] == sorted(expected_defines("ring", method))
    assert stats["pt"]["device_bytes"] < stats["sms"]["device_bytes"] < stats["reuse"]["device_bytes"]
    n = SIDE * SIDE
    # pt: the scene and its two per-pixel pass outputs (float4 sum, int non-finite count)
    rq = structs.DTYPES["SMSRequest"].itemsize
    assert stats["sms"]["device_bytes"] - stats["pt"]["device_bytes"] >= n * 4 * 2 * rq  # 4 spp x 2 requests a pixel


def _verbose_render(args, capsys):
    code = cli_main(["render", *args, "--verbose", "--quiet"])
    assert code == 0
    return capsys.readouterr().err


def test_render_verbose_prints_features_and_memory_plan(tmp_path, capsys):
    out, stats_path = tmp_path / "box.exr", tmp_path / "stats.json"
    err = _verbose_render(["box", "--spp", "1", "--width", str(SIDE), "--height", str(SIDE), "-o", str(out), "--stats", str(stats_path)], capsys)
    assert "features: HAS_AREA_LIGHT HAS_DIFFUSE HAS_RECTANGLE HAS_SPHERE" in err.splitlines()
    plan = dict((m.group(1), int(m.group(2))) for m in re.finditer(r"^\s+buffer (\S+)\s+(\d+) bytes$", err, re.M))
    n = SIDE * SIDE
    size = {k: structs.DTYPES[k].itemsize for k in ("ShapeInfo", "AnalyticPrim", "Material", "Light", "CameraParams", "SceneConsts")}
    # the box: 7 shapes (6 rectangles and a sphere, all analytic), 4 materials, 1 light
    assert plan == {
        "bvh": plan["bvh"],
        "shapes": 7 * size["ShapeInfo"],
        "analytic": 7 * size["AnalyticPrim"],
        "materials": 4 * size["Material"],
        "lights": size["Light"],
        "camera": size["CameraParams"],
        "consts": size["SceneConsts"],
        "pass.rgb": 16 * n,
        "pass.nonfinite": 4 * n,
    }
    assert plan["bvh"] > 0
    stats = json.loads(stats_path.read_text())
    assert stats["device_bytes"] == sum(plan.values())


def test_everything_enabled_program_renders_the_same_image():
    """Switches only add code: the box with every content switch on gives the same pixels as its
    own program (same samples, same arithmetic on the code paths the box takes)."""
    scene = load_scene("box", width=SIDE, height=SIDE)
    own = engine.run_passes(engine.open_session(scene, "pt", "cpu", log=lambda m: None), spp=2, seed=3)
    sess = engine.open_session(scene, "pt", "cpu", log=lambda m: None, extra_defines=dict.fromkeys(ALL_CONTENT, 1))
    assert sess.features.names == sorted(ALL_CONTENT)
    everything = engine.run_passes(sess, spp=2, seed=3)
    assert everything.stats["features"] == sorted(ALL_CONTENT)
    np.testing.assert_array_equal(everything.image, own.image)


# ---- build cache and warm ---------------------------------------------------------------------

def _fresh_env(cache_dir: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "POCL_CACHE_DIR"}
    env["CAUSTICL_CACHE_DIR"] = str(cache_dir)
    return env


def _causticl(args, env) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "causticl.commands.cli", *args], env=env, capture_output=True, text=True, timeout=600, cwd=REPO)


def _tree(path: Path) -> tuple[int, int]:
    files = [p for p in path.rglob("*") if p.is_file()] if path.exists() else []
    return len(files), sum(p.stat().st_size for p in files)


@pytest.mark.slow
def test_warm_then_cache_info_and_clear(tmp_path):
    """A cold `warm` compiles and fills both caches (programs, PoCL native code); a second one
    finds everything cached; `cache info` reports what is on disk; `cache clear` empties it."""
    root = tmp_path / "cache"
    env = _fresh_env(root)
    cold = _causticl(["warm", "box", "--methods", "pt,sms", "--device", "cpu"], env)
    assert cold.returncode == 0, cold.stderr
    lines = cold.stdout.splitlines()
    assert re.fullmatch(r"compiling kernels for .+\.\.\.", lines[0])
    assert re.fullmatch(r"  box pt: compiled in \d+\.\d\d s \(4 switches\), first launch \d+\.\d\d s", lines[1])
    assert lines[2] == "  box sms: same program as pt"  # no caster: SMS renders with the PT program
    pocl_files, _ = _tree(root / "pocl")
    assert pocl_files > 0  # PoCL's native code landed in causticl's cache folder

    warm = _causticl(["warm", "box", "--methods", "pt", "--device", "cpu"], env)
    assert warm.returncode == 0, warm.stderr
    assert re.fullmatch(r"  box pt: cached in \d+\.\d\d s \(4 switches\), first launch \d+\.\d\d s", warm.stdout.splitlines()[1])

    nbin = len(list((root / "programs").rglob("*.bin")))
    assert nbin >= 2  # at least the box's program and the BVH builder's
    _, prog_bytes = _tree(root / "programs")
    pocl_files, pocl_bytes = _tree(root / "pocl")
    info = _causticl(["cache", "info"], env)
    assert info.returncode == 0, info.stderr
    mib = 2**20
    assert info.stdout.splitlines() == [
        f"path:      {root}",
        f"programs:  {nbin} ({prog_bytes / mib:.1f} MiB)",
        f"pocl:      {root / 'pocl'} ({pocl_files} files, {pocl_bytes / mib:.1f} MiB)",
        f"total:     {(prog_bytes + pocl_bytes) / mib:.1f} MiB",
    ]
    cleared = _causticl(["cache", "clear"], env)
    assert cleared.returncode == 0, cleared.stderr
    assert cleared.stdout.strip() == f"cleared {(prog_bytes + pocl_bytes) / mib:.1f} MiB"
    assert _tree(root / "programs") == (0, 0) and _tree(root / "pocl") == (0, 0)
    again = _causticl(["cache", "info"], env)
    assert again.stdout.splitlines()[1] == "programs:  0 (0.0 MiB)"


def test_cache_info_counts_and_clear_frees(tmp_path, monkeypatch):
    monkeypatch.setenv(cache.CACHE_ENV, str(tmp_path))
    payloads = [b"a" * 100, b"b" * 3000, b"c" * 7]
    for i, p in enumerate(payloads):
        cache.store_binary(cache.program_key([str(i)]), p)
    (tmp_path / "pocl" / "xy").mkdir(parents=True)
    (tmp_path / "pocl" / "xy" / "k.so").write_bytes(b"z" * 500)
    info = cache.info()
    header = len(b"CAUSTICL-PROGRAM-1\n") + 32  # magic line and sha256 in front of each entry
    assert info["programs"] == 3
    assert info["program_bytes"] == sum(len(p) + header for p in payloads)
    assert (info["pocl_files"], info["pocl_bytes"]) == (1, 500)
    assert info["pocl_path"] == str(tmp_path / "pocl")
    assert cache.clear() == info["program_bytes"] + 500
    assert cache.info()["total_bytes"] == 0
    assert cache.load_binary(cache.program_key(["0"])) is None


def test_unwritable_cache_does_not_fail_a_build(tmp_path, monkeypatch, cl_env):
    """A cache that cannot be written (here `programs` is a file) costs rebuilds, never a render."""
    monkeypatch.setenv(cache.CACHE_ENV, str(tmp_path))
    (tmp_path / "programs").write_text("not a folder")
    device, ctx, _ = cl_env
    src = "__kernel void k(__global int* a) { a[get_global_id(0)] = 1; }"
    first = program.build(ctx, device, [("tests/unwritable.cl", src)], {})
    second = program.build(ctx, device, [("tests/unwritable.cl", src)], {})
    assert not first.cache_hit and not second.cache_hit
    assert cache.info()["programs"] == 0


def test_cached_build_is_fast(loaded, cl_env):
    """Acceptance: a cached build (binary from disk, driver load) under half a second."""
    device, ctx, _ = cl_env
    engine.build_program(loaded["slab"], "reuse", device, ctx)  # fills the cache if it was cold
    _, _, built = engine.build_program(loaded["slab"], "reuse", device, ctx)
    assert built.cache_hit
    assert built.build_s < 0.5
