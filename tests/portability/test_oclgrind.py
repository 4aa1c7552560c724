"""Each method's kernels under Oclgrind, which checks every memory access of every work-item:
out-of-bounds and invalid reads and writes, reads of uninitialized memory, a read of a buffer
created WRITE_ONLY. It reports them on stderr and lets the render finish, so each render runs in
its own process and the test reads that process's stderr.

pt runs pt_pass; sms, sms-unbiased and mnee run pt_pass and sms_pass under their switches;
reuse runs pt_pass, reuse_record and reuse_pass. Under the simulator a tiny render still takes
about a minute: the default run checks pt and sms (pt_pass and sms_pass, every switch the
ring needs), the rest is marked slow.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from platforms import skip_unless_present

REPO = Path(__file__).resolve().parents[2]
# Oclgrind's diagnostics, and its fatal errors (a kernel it cannot load).
REPORT = re.compile(r"invalid|uninitiali[sz]ed|error|oclgrind|out of bounds|data race", re.I)
SIZE = (8, 6)
# Seconds one simulated render may take before the test gives up on it.
TIMEOUT_S = 480


def oclgrind_render(method: str, out: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(REPO / "hostpy") + os.pathsep + os.environ.get("PYTHONPATH", ""))
    cmd = [sys.executable, "-m", "causticl.commands.cli", "render", "ring", "--method", method, "--width", str(SIZE[0]), "--height", str(SIZE[1])]
    cmd += ["--spp", "1", "--device", "oclgrind", "--quiet", "-o", str(out)]
    return subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=TIMEOUT_S)


@pytest.mark.parametrize(
    "method",
    ["pt", "sms", pytest.param("sms-unbiased", marks=pytest.mark.slow), pytest.param("mnee", marks=pytest.mark.slow), pytest.param("reuse", marks=pytest.mark.slow)],
)
def test_kernels_clean_under_oclgrind(method, tmp_path):
    skip_unless_present("oclgrind")
    p = oclgrind_render(method, tmp_path / "out.exr")
    reports = [ln for ln in p.stderr.splitlines() if REPORT.search(ln)]
    assert p.returncode == 0, p.stderr[-2000:]
    assert not reports, "\n".join(reports[:20])
    assert (tmp_path / "out.exr").is_file()
