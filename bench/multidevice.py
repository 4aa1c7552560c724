"""Throughput of one device against the same device split into two sub-devices (PoCL CPU fission),
and CPU + GPU where a GPU is present; efficiency = the split's throughput over the sum of its
parts measured alone.

    python bench/multidevice.py [--spp 16] [--scene gold-ring] [--methods pt,sms,reuse]
"""

from __future__ import annotations

import argparse

from common import REPO, print_table

from causticl.opencl.device import list_devices, select_devices
from causticl.rendering.engine import render
from causticl.scene import load_scene


def throughput(scene, method, spp, device=None, split=None):
    render(scene, method=method, spp=1, device=device, split_devices=split, progress=False)  # builds
    r = render(scene, method=method, spp=spp, device=device, split_devices=split, progress=False)
    return scene.width * scene.height * spp / r.stats["time_s"], r


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--scene", default="gold-ring")
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--height", type=int, default=240)
    ap.add_argument("--methods", default="pt,sms,reuse")
    args = ap.parse_args()
    path = REPO / "scenes" / f"{args.scene}.xml"
    sc = load_scene(path if path.exists() else args.scene, width=args.width, height=args.height)
    rows = []
    cpu = select_devices("cpu")[0]
    subs = select_devices("cpu", 2)
    for method in args.methods.split(","):
        whole, _ = throughput(sc, method, args.spp, device=cpu)
        parts = [throughput(sc, method, args.spp, device=s)[0] for s in subs]
        split, r = throughput(sc, method, args.spp, device="cpu", split=2)
        rows.append({"method": method, "devices": "cpu (2 CU)", "Msamples/s": whole / 1e6})
        for i, p in enumerate(parts):
            rows.append({"method": method, "devices": f"sub {i} alone (1 CU)", "Msamples/s": p / 1e6})
        rows.append({"method": method, "devices": "sub 0 + sub 1", "Msamples/s": split / 1e6, "efficiency": split / sum(parts), "vs whole": split / whole,
                     "tiles": "/".join(str(d["tiles"]) for d in r.stats["devices"])})
        gpus = [d for d in list_devices() if d.is_gpu]
        if gpus:
            g, _ = throughput(sc, method, args.spp, device=gpus[0])
            both, rb = throughput(sc, method, args.spp, device=f"{cpu.spec},{gpus[0].spec}")
            rows.append({"method": method, "devices": "gpu", "Msamples/s": g / 1e6})
            rows.append({"method": method, "devices": "cpu + gpu", "Msamples/s": both / 1e6, "efficiency": both / (whole + g)})
    print(f"{args.scene} {args.width}x{args.height}, {args.spp} spp")
    print_table(rows, ["method", "devices", "Msamples/s", "efficiency", "vs whole", "tiles"])


if __name__ == "__main__":
    main()
