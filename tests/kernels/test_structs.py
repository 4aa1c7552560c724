"""Every host dtype matches its C declaration, field by field."""

import numpy as np
from kernel_harness import build, run

from causticl.integrators import sms  # noqa: F401
from causticl.normalmaps import convert as normalmap  # noqa: F401  (modules that register their structs)
from causticl.opencl import structs


def test_struct_layouts_match_c(cl_env):
    names = sorted(structs.FIELDS)
    src, rows = structs.layout_probe_source(names)
    out = np.full(len(rows), -1, np.int32)
    run(cl_env, build(cl_env, src), "struct_layout", 1, out)
    for (name, field), c_value in zip(rows, out):
        dt = structs.DTYPES[name]
        expected = dt.itemsize if field == "sizeof" else dt.fields[field][1]
        assert c_value == expected, f"{name}.{field}: C says {c_value}, numpy says {expected}"
