"""Device selection on made-up platform lists: no OpenCL runtime is called.

The lists copy what real runtimes report: Oclgrind's simulator claims every device type (GPU
included), PoCL's CPU device is named after the processor with a `pthread-` prefix, Intel's CPU
runtime names it after the processor alone.
"""

from __future__ import annotations

from types import SimpleNamespace

import pyopencl as cl
import pytest

from causticl.errors import DeviceError, InputError
from causticl.opencl import device as device_mod
from causticl.opencl import icd
from causticl.opencl.device import Device, select_devices

OCLGRIND = ("Oclgrind", "OpenCL 1.2 (Oclgrind 21.10)")
INTEL = ("Intel(R) OpenCL", "OpenCL 3.0 LINUX")
POCL = ("Portable Computing Language", "OpenCL 3.0 PoCL 3.0-rc2")
NVIDIA = ("NVIDIA CUDA", "OpenCL 3.0 CUDA 12.4")
ALL_TYPES = cl.device_type.CPU | cl.device_type.GPU | cl.device_type.ACCELERATOR


def fake_devices(*platforms):
    """Device objects for (platform (name, version), [(device name, type), ...]) pairs, indexed
    as list_devices indexes them."""
    out = []
    for pi, (plat, devs) in enumerate(platforms):
        p = SimpleNamespace(name=plat[0], version=plat[1])
        for di, (name, kind) in enumerate(devs):
            out.append(Device(SimpleNamespace(name=name, type=kind, platform=p), pi, di))
    return out


@pytest.fixture
def present(monkeypatch):
    def use(*platforms):
        devs = fake_devices(*platforms)
        monkeypatch.setattr(device_mod, "list_devices", lambda: devs)
        monkeypatch.delenv(device_mod.DEVICE_ENV, raising=False)
        return devs

    return use


def specs(devs):
    return [d.spec for d in devs]


def test_default_skips_the_simulator_and_prefers_pocl_among_cpus(present):
    present((OCLGRIND, [("Oclgrind Simulator", ALL_TYPES)]), (INTEL, [("AMD EPYC", cl.device_type.CPU)]), (POCL, [("pthread-AMD EPYC", cl.device_type.CPU)]))
    assert specs(select_devices()) == ["2:0"]
    assert specs(select_devices("cpu")) == ["2:0"]
    assert specs(select_devices("all")) == ["1:0", "2:0"]


def test_default_prefers_a_real_gpu(present):
    present((OCLGRIND, [("Oclgrind Simulator", ALL_TYPES)]), (POCL, [("pthread-Xeon", cl.device_type.CPU)]), (NVIDIA, [("NVIDIA H100", cl.device_type.GPU)]))
    assert specs(select_devices()) == ["2:0"]
    assert specs(select_devices("gpu")) == ["2:0"]


def test_gpu_word_never_means_the_simulator(present):
    present((OCLGRIND, [("Oclgrind Simulator", ALL_TYPES)]), (POCL, [("pthread-Xeon", cl.device_type.CPU)]))
    with pytest.raises(InputError, match="no device matches 'gpu'"):
        select_devices("gpu")


def test_platform_words_case_insensitive(present):
    # On an Intel processor PoCL's device name contains "Intel" too: the platform name wins.
    present((POCL, [("pthread-Intel(R) Xeon(R)", cl.device_type.CPU)]), (INTEL, [("Intel(R) Xeon(R)", cl.device_type.CPU)]), (OCLGRIND, [("Oclgrind Simulator", ALL_TYPES)]))
    assert specs(select_devices("intel")) == ["1:0"]
    assert specs(select_devices("INTEL")) == ["1:0"]
    assert specs(select_devices("pocl")) == ["0:0"]
    assert specs(select_devices("Portable")) == ["0:0"]
    assert specs(select_devices("oclgrind")) == ["2:0"]
    assert specs(select_devices("oclgrind,pocl")) == ["2:0", "0:0"]


def test_older_spec_forms_still_work(present):
    present((INTEL, [("AMD EPYC", cl.device_type.CPU)]), (POCL, [("pthread-AMD EPYC", cl.device_type.CPU)]))
    assert specs(select_devices("1:0")) == ["1:0"]
    assert specs(select_devices("pthread")) == ["1:0"]
    # A part of a device name two runtimes share goes to the preferred one.
    assert specs(select_devices("epyc")) == ["1:0"]


def test_missing_platform_names_the_extra(present):
    present((POCL, [("pthread-AMD EPYC", cl.device_type.CPU)]))
    for word in ("intel", "oclgrind"):
        with pytest.raises(InputError, match=r'--device .*causticl\[portability\]'):
            select_devices(word)
    with pytest.raises(InputError, match="no device matches 'warp-drive'"):
        select_devices("warp-drive")


def test_only_a_simulator_is_no_default(present):
    present((OCLGRIND, [("Oclgrind Simulator", ALL_TYPES)]))
    with pytest.raises(DeviceError, match="--device oclgrind"):
        select_devices()
    assert specs(select_devices("oclgrind")) == ["0:0"]


def test_packaged_runtime_added_to_the_loader_list(tmp_path, monkeypatch):
    lib = tmp_path / "lib" / icd.PACKAGED_RUNTIMES["Intel(R) OpenCL"]
    lib.parent.mkdir()
    lib.write_bytes(b"")
    monkeypatch.setattr(icd, "_prefixes", lambda: [tmp_path])
    monkeypatch.delitem(__import__("sys").modules, "pyopencl._cl")  # as if not imported yet
    env = {icd.ICD_FILES_ENV: "/opt/mine/libvendor.so"}
    assert icd.configure_icd_loader(env) == [str(lib)]
    assert env[icd.ICD_FILES_ENV] == f"/opt/mine/libvendor.so:{lib}"
    assert icd.configure_icd_loader(env) == []  # listed already: not twice
    assert icd.configure_icd_loader({icd.AUTO_ENV: "0"}) == []
