"""Each method's kernels under Oclgrind, which checks every memory access of every work-item:
out-of-bounds and invalid reads and writes, reads of uninitialized memory, a read of a buffer
created WRITE_ONLY. It reports them on stderr and lets the render finish, so each render runs in
its own process and the test reads that process's stderr.

pt runs pt_pass; sms, sms-unbiased and mnee run pt_pass and sms_pass under their switches;
reuse runs pt_pass, reuse_record and reuse_pass. Under the simulator a tiny render still takes
about a minute, and its uninitialized-value checker (OCLGRIND_UNINITIALIZED) triples that: the
default run checks pt with it and sms without (pt_pass and sms_pass), the rest is marked slow.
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


def oclgrind_render(method: str, out: Path, uninitialized: bool) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(REPO / "hostpy") + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env["OCLGRIND_UNINITIALIZED"] = "1" if uninitialized else "0"
    cmd = [sys.executable, "-m", "causticl.commands.cli", "render", "ring", "--method", method, "--width", str(SIZE[0]), "--height", str(SIZE[1])]
    cmd += ["--spp", "1", "--device", "oclgrind", "--quiet", "-o", str(out)]
    return subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=TIMEOUT_S)


SLOW = pytest.mark.slow


@pytest.mark.parametrize(
    "method, uninitialized",
    [
        ("pt", True),
        ("sms", False),
        pytest.param("sms", True, marks=SLOW),
        pytest.param("sms-unbiased", True, marks=SLOW),
        pytest.param("mnee", True, marks=SLOW),
        pytest.param("reuse", True, marks=SLOW),
    ],
)
def test_kernels_clean_under_oclgrind(method, uninitialized, tmp_path):
    skip_unless_present("oclgrind")
    p = oclgrind_render(method, tmp_path / "out.exr", uninitialized)
    reports = [ln for ln in p.stderr.splitlines() if REPORT.search(ln)]
    assert p.returncode == 0, p.stderr[-2000:]
    assert not reports, "\n".join(reports[:20])
    assert (tmp_path / "out.exr").is_file()
