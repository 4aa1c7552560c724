"""Names and limits that the scene loaders, the Python API and the command line share.

The method list lives here, at the bottom of the layers, because the scene files name a method
(`render.method`) and the loaders validate it before any integrator exists; the integrator
registry (causticl.integrators.registry) checks at import that it has a class for each name.
"""

from __future__ import annotations

# Every rendering method, in the order the documentation and `--help` list them.
METHODS = ("pt", "sms", "sms-unbiased", "mnee", "reuse")
# The methods that solve specular chains with manifold walks (everything but the path tracer).
SMS_METHODS = tuple(m for m in METHODS if m != "pt")
