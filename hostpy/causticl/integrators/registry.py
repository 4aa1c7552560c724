"""The integrator class of each method.

Each integrator module registers its classes with the method names they serve
(base.register_integrator, in the spirit of Mitsuba 3's register_integrator). This module imports
them all, so that the table is complete once it is imported, and checks at import that every
method of causticl.scene.checks.METHODS (the one method list) has a class and that no class
serves a method outside it.
"""

from __future__ import annotations

from causticl.integrators import reuse, sms  # noqa: F401  (importing them registers their classes)
from causticl.integrators.base import INTEGRATORS, PassIntegrator
from causticl.scene.checks import METHODS


def check_complete(table: dict[str, type], methods: tuple[str, ...]) -> None:
    """Raises unless `table` serves exactly `methods`."""
    missing = [m for m in methods if m not in table]
    unknown = sorted(m for m in table if m not in methods)
    if missing or unknown:
        raise RuntimeError(f"integrator registry: methods without a class {missing}, classes for unknown methods {unknown}")


check_complete(INTEGRATORS, METHODS)


def integrator_for(method: str) -> type[PassIntegrator]:
    """The class registered for `method`; ValueError for a method nobody serves."""
    try:
        return INTEGRATORS[method]
    except KeyError:
        raise ValueError(method) from None


def integrator_class(method: str, features) -> type[PassIntegrator]:
    """The integrator for a method; a scene without specular casters needs no SMS at all."""
    if method == "pt" or not features.has("SMS"):
        return PassIntegrator
    return integrator_for(method)
