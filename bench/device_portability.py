"""Device portability benchmark: `causticl bench devices` with its full settings (reference of
bench_devices.FULL.reference_time seconds on the first device, the scene at its own size,
bench_devices.FULL.spp samples per pixel, 2^20 rays at five work-group sizes, cold first
launches) on every OpenCL device present.

    python bench/device_portability.py [--scene S] [--json FILE] [--device SPEC]

Writes bench/results/device_portability-<scene>.json unless --json says otherwise, and prints
the table.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from causticl.commands import cli
from causticl.commands.bench_devices import DEFAULT_SCENE

RESULTS = Path(__file__).resolve().parent / "results"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scene", default=DEFAULT_SCENE)
    p.add_argument("--json", help="results file (default bench/results/device_portability-<scene>.json)")
    p.add_argument("--device", help="devices to bench (default all)")
    args = p.parse_args(argv)
    out = args.json or str(RESULTS / f"device_portability-{Path(args.scene).stem}.json")
    cmd = ["bench", "devices", "--scene", args.scene, "--json", out]
    if args.device:
        cmd += ["--device", args.device]
    return cli.main(cmd)


if __name__ == "__main__":
    sys.exit(main())
