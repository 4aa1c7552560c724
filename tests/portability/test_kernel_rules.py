"""The inlining rule of kernels/common/math.h holds for every program: on a compiler other than
PoCL, `inline` is redefined (forced) before any function uses it, so no helper escapes it."""

from __future__ import annotations

import re
import pytest

from causticl.opencl import kernelsrc
from causticl.paths import package_data_dir
from causticl.scene import load_scene
from causticl.upload import scenegpu
from causticl.upload.features import derive_features

ENTRIES = sorted(p.name for p in (package_data_dir("kernels") / "passes").glob("*.cl"))
# A line of code (not a directive) that uses the keyword.
USE = re.compile(r"^(?!\s*#)[^\n]*\binline\b", re.M)


@pytest.mark.parametrize("entry", ENTRIES)
@pytest.mark.parametrize("device_defines, forced", [({}, True), ({"CAUSTICL_POCL": 1}, False), ({"CAUSTICL_OCLGRIND": 1}, False)])
def test_inline_forced_before_first_use(entry, device_defines, forced):
    f = derive_features(load_scene("ring", width=8, height=6), "reuse")
    gen = {"generated/scene_args.h": scenegpu.scene_args_header(f)}
    src = kernelsrc.assemble([f"passes/{entry}"], {"LOCAL_SIZE": 64, **device_defines, **f.defines}, generated=gen).source
    first_use = USE.search(src).start()
    define = src.find("#define inline ")
    if forced:
        assert 0 <= define < first_use
    else:
        assert define < 0
