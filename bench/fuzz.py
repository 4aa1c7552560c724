"""Long fuzzing run of scene files and meshes: the strategies of tests/fuzz_scenes.py (which
tests/scene/test_fuzz.py runs with a few fixed examples in CI) with many random examples.

    python bench/fuzz.py                          # 2000 examples of each kind
    python bench/fuzz.py --examples 200 --only toml,mesh
    python bench/fuzz.py --cli 50                 # also 50 cases through the causticl CLI

Every case either renders (8x6, 1 spp) with finite pixels and no non-finite samples or is
refused with a one-line InputError (exit status 2 through the CLI). A failing case is shrunk by
hypothesis and printed with its mutation; the run goes on with the other kinds. Outcome counts
per kind at the end; exit status 1 if any kind failed.
"""

from __future__ import annotations

import argparse
import collections
import sys
import tempfile
import time
import traceback
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "tests" / "support"))

import fuzz_scenes as fz  # noqa: E402
from hypothesis import HealthCheck, given, note, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

# Each kind's cases; "cli" sends mutated scenes through the causticl command, a process each.
STRATEGIES = {
    "toml": fz.toml_scene,
    "xml": fz.xml_scene,
    "mesh": fz.mesh_case,
    "cli": lambda: st.one_of(fz.toml_scene(), fz.xml_scene()),
}


def run_kind(kind: str, examples: int, folder: Path, counts: collections.Counter) -> bool:
    """Runs `examples` cases of one kind; True if none failed."""
    conf = settings(max_examples=examples, deadline=None, database=None, print_blob=True,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much])
    n = [0]

    def fresh() -> Path:
        n[0] += 1
        return folder / f"{kind}{n[0]}"

    @conf
    @given(case=STRATEGIES[kind]())
    def one(case):
        d = fresh()
        path, method, what = fz.case_file(d, case)
        note(what)
        outcome = fz.cli_render_or_refuse(path, method, d) if kind == "cli" else fz.render_or_refuse(path, method)
        counts[(kind, outcome)] += 1

    t0 = time.monotonic()
    try:
        one()
        ok = True
    except Exception:  # hypothesis re-raises the shrunk failure: print it, go on
        traceback.print_exc()
        ok = False
    print(f"{kind}: {counts[(kind, 'rendered')]} rendered, {counts[(kind, 'refused')]} refused, "
          f"{'ok' if ok else 'FAILED'} ({time.monotonic() - t0:.0f} s)", flush=True)
    return ok


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--examples", type=int, default=2000, help="examples per kind (toml, xml, mesh)")
    ap.add_argument("--only", default="toml,xml,mesh", help="comma list of kinds: toml, xml, mesh")
    ap.add_argument("--cli", type=int, default=0, help="also this many cases through the causticl CLI (a process each)")
    args = ap.parse_args(argv)
    kinds = [k.strip() for k in args.only.split(",") if k.strip()]
    bad = [k for k in kinds if k not in ("toml", "xml", "mesh")]
    if bad:
        ap.error(f"unknown kind {bad[0]!r}")
    counts: collections.Counter = collections.Counter()
    results = []
    with tempfile.TemporaryDirectory(prefix="causticl-fuzz-") as tmp:
        for kind in kinds:
            results.append(run_kind(kind, args.examples, Path(tmp), counts))
        if args.cli:
            results.append(run_kind("cli", args.cli, Path(tmp), counts))
    return 0 if all(results) else 1


if __name__ == "__main__":
    sys.exit(main())
