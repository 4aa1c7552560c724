"""The method -> integrator table: complete at import, one class per method."""

import pytest

from causticl.integrators import registry
from causticl.integrators.base import INTEGRATORS, PassIntegrator, register_integrator
from causticl.integrators.reuse import ReuseIntegrator
from causticl.integrators.sms import SMSIntegrator
from causticl.scene.checks import METHODS


class _Features:
    def __init__(self, sms: bool):
        self.sms = sms

    def has(self, name: str) -> bool:
        return name == "SMS" and self.sms


def test_every_method_has_its_class():
    assert set(INTEGRATORS) == set(METHODS)
    assert registry.integrator_for("pt") is PassIntegrator
    assert {registry.integrator_for(m) for m in ("sms", "sms-unbiased", "mnee")} == {SMSIntegrator}
    assert registry.integrator_for("reuse") is ReuseIntegrator
    with pytest.raises(ValueError):
        registry.integrator_for("bdpt")


def test_a_scene_without_casters_needs_no_sms():
    for m in METHODS:
        assert registry.integrator_class(m, _Features(sms=False)) is PassIntegrator
        assert registry.integrator_class(m, _Features(sms=True)) is registry.integrator_for(m)


def test_the_check_names_what_is_missing_or_unknown():
    with pytest.raises(RuntimeError, match=r"without a class \['reuse'\].*unknown methods \['bdpt'\]"):
        registry.check_complete({"pt": PassIntegrator, "bdpt": PassIntegrator}, ("pt", "reuse"))


def test_a_method_has_one_class():
    with pytest.raises(ValueError, match="served by SMSIntegrator"):
        register_integrator("sms")(type("Other", (PassIntegrator,), {}))
    assert INTEGRATORS["sms"] is SMSIntegrator


def test_only_reuse_keeps_its_tiles_on_one_device():
    assert ReuseIntegrator.needs_static_tiles
    assert not SMSIntegrator.needs_static_tiles and not PassIntegrator.needs_static_tiles
