"""The main test-split comparison of the scene prior, assembled from the runs that computed it.

``lofo.py`` already selects on every test image: its held-out-family fold uses the shipped prior
and the default's configuration (chosen on val exactly as the default is), and no-pairwise does
not depend on the prior. So the main table (shipped prior, every test image) takes: for the
held-out family's images the full method and the paper's configuration from ``lofo.py``'s
fold, for the other families from a ``prior_study.py`` run on them (``--study``; configurations
``full`` and ``paper``), and no-pairwise from ``lofo.py`` for all. Scores as ``prior_study.py``:
LocAng P / R / F1 per occlusion bin and family, differences against no-pairwise with a 95%
paired bootstrap over images (2000 resamples, seed 0).

Example::

    python benchmarks/prior_tables.py --lofo benchmarks/results/prior_v2/lofo_simulated.json \\
        --study benchmarks/results/prior_v2/test_trainfamilies_simulated.json \\
        --out benchmarks/results/prior_v2/test300_simulated
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from prior_study import table  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lofo", type=Path, required=True)
    ap.add_argument("--study", type=Path, required=True)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    from seethrough_pgm.synth.scenes import HELD_OUT_FAMILY

    lofo = json.loads(args.lofo.read_text())
    study = json.loads(args.study.read_text())
    held = lofo["folds"][HELD_OUT_FAMILY]
    chosen = lofo["grid"][held["chosen"]]
    if study["configs"]["full"] != chosen:
        raise SystemExit(f"--study's full configuration {study['configs']['full']} is not the one chosen "
                         f"for the held-out family {chosen}")
    rows: dict[str, list] = {"no_pairwise": [], "full": [], "paper": []}
    fams, stems = [], []
    for i, s in enumerate(study["stems"]):
        stems.append(s)
        fams.append(study["families"][i])
        for k in ("full", "paper"):
            rows[k].append(study["per_image_counts"][k][i])
    for fam, fold in lofo["folds"].items():
        pos = {s: i for i, s in enumerate(fold["stems"])}
        if fam == HELD_OUT_FAMILY:
            for s, i in pos.items():
                stems.append(s)
                fams.append(fam)
                for k in ("full", "paper"):
                    rows[k].append(fold["per_image_counts"][k][i])
    nopw = {}
    for fold in lofo["folds"].values():
        for i, s in enumerate(fold["stems"]):
            nopw[s] = fold["per_image_counts"]["no_pairwise"][i]
    rows["no_pairwise"] = [nopw[s] for s in stems]
    arr = {k: np.asarray(v, float) for k, v in rows.items()}
    cmd = "python benchmarks/prior_tables.py " + " ".join(argv if argv is not None else sys.argv[1:])
    title = (f"# {len(stems)} test images, simulated maps, shipped prior; full = {json.dumps(chosen)} "
             "(chosen on val), paper = `InferenceConfig.paper()`; same candidates for every configuration")
    lines, res = table(["full", "paper", "no_pairwise"], arr, fams, "no_pairwise", title)
    lines[1:1] = ["", f"`{cmd}`"]
    text = "\n".join(lines)
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.with_suffix(".json").write_text(json.dumps(
        {"command": cmd, "images": len(stems), "full": chosen, "results": res,
         "stems": stems, "families": fams, "per_image_counts": {k: v.tolist() for k, v in arr.items()}},
        indent=1) + "\n")
    args.out.with_suffix(".md").write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
