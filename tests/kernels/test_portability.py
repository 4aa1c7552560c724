"""The kernels as other drivers get them: without the PoCL switches (standard OpenCL builtins
instead of clang's, no x86 traversal paths). PoCL's compiler checks that this form still builds,
in the largest programs (normal maps, meshes, chains, reuse, the float64 walk)."""

import pyopencl as cl
import pytest

from causticl.opencl import kernelsrc
from causticl.integrators.registry import integrator_class
from causticl.scene import load_scene
from causticl.upload import scenegpu
from causticl.upload.features import derive_features


@pytest.mark.parametrize("scene_name, method, fp64", [("plane", "sms", False), ("slab", "reuse", True)])
def test_generic_form_builds(cl_env, scene_name, method, fp64):
    _, ctx, _ = cl_env
    sc = load_scene(scene_name, width=16, height=16)
    f = derive_features(sc, method, walk_fp64=fp64, caustics_layer=True)
    defines = {"LOCAL_SIZE": 64, **f.defines}
    if fp64:
        defines["CAUSTICL_HAS_FP64"] = 1
    src = kernelsrc.assemble(integrator_class(method, f).entries, defines, generated={"generated/scene_args.h": scenegpu.scene_args_header(f)}).source
    assert "__builtin_sqrtf" not in src  # the generic math forms were chosen
    cl.Program(ctx, src).build(options=["-cl-std=CL1.2"] + [f"-D{k}={v}" for k, v in defines.items()])
