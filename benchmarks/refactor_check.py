"""Compare ``seethrough run`` mockups with the committed refactoring baseline.

    python benchmarks/refactor_check.py MOCKUPS_DIR [--baseline benchmarks/results/refactor_baseline]

MOCKUPS_DIR holds ``NNNNN/mockup.json`` as ``seethrough run`` writes them (see the baseline's
README for the command). Equal means equal after dropping the timings and ``inference.run_key``.
Exit status 0 when every mockup matches, 1 otherwise (the differing JSON paths are printed).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from determinism_under_load import comparable, differences  # noqa: E402


def strip(mockup: dict) -> dict:
    m = comparable(mockup)
    m.get("inference", {}).pop("run_key", None)
    return m


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mockups", type=Path)
    ap.add_argument("--baseline", type=Path,
                    default=Path(__file__).resolve().parent / "results" / "refactor_baseline")
    a = ap.parse_args(argv)
    base = sorted(a.baseline.glob("*.mockup.json"))
    if not base:
        print(f"no *.mockup.json in {a.baseline}", file=sys.stderr)
        return 2
    bad = 0
    for b in base:
        name = b.name.split(".")[0]
        got = a.mockups / name / "mockup.json"
        if not got.is_file():
            print(f"{name}: missing {got}")
            bad += 1
            continue
        diff = differences(strip(json.loads(b.read_text())), strip(json.loads(got.read_text())))
        if diff:
            bad += 1
            print(f"{name}: {len(diff)} differences, e.g. {diff[:5]}")
    print(f"{len(base) - bad}/{len(base)} mockups equal to the baseline")
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
