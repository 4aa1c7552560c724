"""Several devices render one frame: PoCL's CPU split into sub-devices."""

import numpy as np
import pyopencl as cl
import pytest
from conftest import REPO

from causticl.errors import DeviceError
from causticl.rendering import engine
from causticl.scene import load_scene


def _scene(name="gold-ring"):
    return load_scene(REPO / "scenes" / f"{name}.xml", width=80, height=60)


@pytest.mark.parametrize("method", ["pt", "sms", "reuse"])
def test_split_render_is_bitwise_the_single_device_render(method):
    sc = _scene()
    one = engine.render(sc, method=method, spp=4, device="cpu", progress=False)
    two = engine.render(sc, method=method, spp=4, device="cpu", split_devices=2, progress=False)
    assert np.array_equal(one.image, two.image)
    devs = two.stats["devices"]
    assert len(devs) == 2 and all(d["tiles"] > 0 and d["samples"] > 0 and d["bytes"] > 0 for d in devs)
    assert sum(d["samples"] for d in devs) == 4 * 80 * 60
    if method != "pt":
        assert two.stats["manifold"]["walks"] == one.stats["manifold"]["walks"]


def test_a_device_that_cannot_build_is_reported_and_the_others_render(monkeypatch):
    sc = _scene("box")
    real = engine.open_session
    calls = []

    def failing(scene, method, device=None, **kw):
        calls.append(device)
        if len(calls) == 2:
            raise DeviceError(f"kernel build failed for {device.name}: simulated")
        return real(scene, method, device, **kw)

    monkeypatch.setattr(engine, "open_session", failing)
    r = engine.render(sc, method="pt", spp=2, device="cpu", split_devices=2, progress=False, log=lambda m: None)
    assert len(r.stats["device_failures"]) == 1 and "simulated" in r.stats["device_failures"][0]["error"]
    ref = real(sc, "pt", "cpu")
    assert np.array_equal(r.image, engine.run_passes(ref, spp=2, seed=0).image)


def test_a_device_failing_mid_render_hands_its_tiles_over():
    sc = _scene("box")
    from causticl.opencl.device import select_devices
    from causticl.rendering.multidevice import open_group

    group = open_group(sc, "pt", select_devices("cpu", 2), engine.open_session, log=lambda m: None)
    victim = group.sessions[1].integrator
    original = victim.run_pass
    state = {"n": 0}

    def flaky(*a, **k):
        state["n"] += 1
        if state["n"] > 1:
            raise cl.MemoryError("simulated out of memory")
        return original(*a, **k)

    victim.run_pass = flaky
    r = engine.run_passes(group.sessions[0], spp=4, seed=0, group=group)
    assert len(r.stats["device_failures"]) == 1
    assert r.stats["nonfinite_samples"] == 0 and np.all(np.isfinite(r.image))
    # Every pixel still got all its samples: the film's per-pixel counts are full.
    assert np.all(r.film.count == 4)


def test_a_resumed_split_render_keeps_every_devices_counters(tmp_path):
    """A multi-device checkpoint held the first session's counters only, so
    the stats of a resumed render lost the other devices' walks."""
    sc = load_scene(REPO / "scenes" / "gold-ring.xml", width=24, height=18)
    ck = tmp_path / "c.ckpt.npz"
    direct = engine.render(sc, method="sms", spp=4, device="cpu", split_devices=2, progress=False)
    engine.render(sc, method="sms", spp=2, device="cpu", split_devices=2, progress=False, checkpoint=(ck, 0.0))
    resumed = engine.render(sc, method="sms", spp=4, device="cpu", split_devices=2, progress=False, resume=ck)
    assert np.array_equal(resumed.image, direct.image)
    assert resumed.stats["manifold"]["walks"] == direct.stats["manifold"]["walks"] > 0
    assert resumed.stats["manifold"]["successes"] == direct.stats["manifold"]["successes"]
