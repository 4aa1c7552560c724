#!/usr/bin/env bash
# On a machine with a GPU: the portability tests with the GPU beside PoCL (every method renders
# finite and repeatable on the GPU and agrees with PoCL's images), then `causticl bench devices
# --quick` on the GPU and PoCL; one summary table at the end. Under 8 minutes: each step has its
# own time limit, and a step that runs out is reported as such.
#
#     bench/gpu_check.sh            (from a checkout, in an environment with causticl's deps)
set -uo pipefail
cd "$(dirname "$0")/.."
export PYTHONPATH="$(pwd)/hostpy${PYTHONPATH:+:$PYTHONPATH}"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
# Seconds per step: the tests build every method's program on the GPU (cold cache) and on PoCL.
TESTS_LIMIT_S=270
BENCH_LIMIT_S=180

timeout "$TESTS_LIMIT_S" python -m pytest -q -p no:cacheprovider tests/portability/test_platform_renders.py \
    -k "gpu or pocl" --junitxml="$work/tests.xml" >"$work/tests.log" 2>&1
tests_rc=$?
timeout "$BENCH_LIMIT_S" python -m causticl.commands.cli bench devices --quick --device gpu,pocl \
    --json "$work/bench.json" >"$work/bench.log" 2>&1
bench_rc=$?

python - "$work" "$tests_rc" "$bench_rc" <<'PY'
import json, sys, xml.etree.ElementTree as ET
from pathlib import Path

work, tests_rc, bench_rc = Path(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
rows = []
if (work / "tests.xml").is_file():
    for case in ET.parse(work / "tests.xml").iter("testcase"):
        state = "failed" if case.find("failure") is not None or case.find("error") is not None else "skipped" if case.find("skipped") is not None else "passed"
        rows.append((case.get("name"), state, f"{float(case.get('time', 0)):.1f} s"))
else:
    rows.append(("tests", "timed out" if tests_rc == 124 else f"exit {tests_rc}", ""))
if (work / "bench.json").is_file():
    for r in json.loads((work / "bench.json").read_text())["results"]:
        if "error" in r:
            rows.append((f"bench {r['device']} {r['walk']}", "failed", r["error"][:40]))
            continue
        mrays = f"{r['rays_per_s'] / 1e6:.1f} Mrays/s" if r.get("rays_per_s") else "-"
        walks = r["render"].get("walks_per_s")
        rows.append((f"bench {r['device']} {r['device_name'][:24]} {r['walk']}", "ok" if r.get("agrees") else "disagrees",
                     f"build {r['build']['cold_s']:.1f} s, {mrays}, {walks or 0:.0f} walks/s"))
else:
    rows.append(("bench devices", "timed out" if bench_rc == 124 else f"exit {bench_rc}", ""))
w = max(len(r[0]) for r in rows)
print(f"{'check':<{w}}  {'result':<10} detail")
for name, state, detail in rows:
    print(f"{name:<{w}}  {state:<10} {detail}")
PY
[ "$tests_rc" -eq 0 ] && [ "$bench_rc" -eq 0 ]
