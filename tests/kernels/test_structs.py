"""Every host dtype matches its C declaration, field by field, and every constant the host shares
with the kernels (opencl/constants.py) has the kernel macro's value."""

import re

import numpy as np
from kernel_harness import build, run

from causticl.integrators import sms  # noqa: F401
from causticl.normalmaps.convert import NM_MAX_LEVELS
from causticl.opencl import constants, kernelsrc, structs
from causticl.upload import normalmaps  # noqa: F401  (modules that register their structs)


def test_struct_layouts_match_c(cl_env):
    names = sorted(structs.FIELDS)
    src, rows = structs.layout_probe_source(names)
    out = np.full(len(rows), -1, np.int32)
    run(cl_env, build(cl_env, src), "struct_layout", 1, out)
    for (name, field), c_value in zip(rows, out):
        dt = structs.DTYPES[name]
        expected = dt.itemsize if field == "sizeof" else dt.fields[field][1]
        assert c_value == expected, f"{name}.{field}: C says {c_value}, numpy says {expected}"


# Constants the host defines outside opencl/constants.py (below the opencl layer), with the
# kernel file that defines their twin.
_OTHER_CONSTANTS = {"NM_MAX_LEVELS": (NM_MAX_LEVELS, "scene/normalmap.h")}


def test_shared_constants_match_c(cl_env):
    headers = {**constants.HEADERS, **{n: h for n, (_, h) in _OTHER_CONSTANTS.items()}}
    expected = {**{n: constants.value(n) for n in constants.HEADERS}, **{n: v for n, (v, _) in _OTHER_CONSTANTS.items()}}
    names = sorted(headers)
    src = constants.probe_source(names, headers)
    out = np.full(len(names), -12345, np.int32)
    run(cl_env, build(cl_env, src, constants.PROBE_DEFINES, name="constants_probe.cl"), "constants_probe", 1, out)
    wrong = [f"{n}: kernel says {int(c)}, host says {expected[n]}" for n, c in zip(names, out) if c != expected[n]]
    assert wrong == []


def test_every_kind_and_flag_of_the_shared_headers_has_a_host_constant():
    """A kind or flag added to structs.h or bsdf/types.h needs its host twin (and so the probe)."""
    found = set()
    for rel in ("common/structs.h", "bsdf/types.h"):
        text = (kernelsrc.kernels_dir() / rel).read_text()
        found |= set(re.findall(r"^#define\s+((?:SHAPE|MAT|TEX|LIGHT|FILTER|BSDF)_\w+)\s+\d+\b", text, re.M))
    assert found and found <= set(constants.HEADERS), sorted(found - set(constants.HEADERS))
