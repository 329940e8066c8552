"""Candidate stages for the prior studies (issue 20, item 1), computed once per image.

The prior studies (``prior_study.py``, ``lofo.py``) compare many configurations and priors on
the SAME candidates of an image: stage (iii) alone. This script runs the detector's maps and the
candidate stage (``SeeThrough.propose``, the shipped default config's candidate settings) once
per image and pickles, per image, everything the selection and its scoring need: the stage, the
camera, the truth (``SceneObjects``), the truths' occlusion bins, all objects' box corners (to
bin the results) and the image's layout family (from the split's manifest).

Maps: the SIMULATED detector (``SimulatedDetector(seed=1)``, as ``seethrough evaluate
--detector simulated``) or the shipped CNN. Images in ``seethrough evaluate``'s order (order
seed 0; ``--limit N``: its random sample). A rerun skips images already cached.

Example::

    python benchmarks/prior_cache.py --data /work/scratch/h20prior/val --out /work/scratch/h20prior/cache_val
"""

from __future__ import annotations

import argparse
import json
import pickle
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from occlusion_aware import chair_truth, keypoint_maps  # noqa: E402


def load_cached(folder: Path) -> list[dict]:
    """The cached records of a folder, in the order they were written (``index.json``)."""
    index = json.loads((folder / "index.json").read_text())
    out = []
    for stem in index["stems"]:
        with open(folder / f"{stem}.pkl", "rb") as fh:
            out.append(pickle.load(fh))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--limit", type=int)
    ap.add_argument("--detector", choices=("simulated", "shipped"), default="simulated")
    args = ap.parse_args(argv)

    import torch

    torch.set_num_threads(1)
    from seethrough_pgm.evaluation.study import load_items
    from seethrough_pgm.inference.config import InferenceConfig
    from seethrough_pgm.pipeline import SeeThrough
    from seethrough_pgm.world.schema import load_annotation

    manifest = json.loads((args.data / "manifest.json").read_text())
    family = {Path(f["annotation"]).stem: f.get("layout") for f in manifest["files"]}
    det, maps = keypoint_maps(args.detector)
    st = SeeThrough(["chair"], detector=det, config=InferenceConfig.load_default())
    items = load_items(args.data, args.limit)
    args.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    for n, item in enumerate(items, 1):
        path = args.out / f"{item.stem}.pkl"
        if path.is_file():
            continue
        ann = load_annotation(item.annotation)
        cam = ann.camera
        stage = st.propose(maps(ann, item), cam)
        gt, gt_bins, corners = chair_truth(ann)
        rec = {"stem": item.stem, "family": family.get(item.stem), "camera": cam, "stage": stage,
               "gt": gt, "gt_bins": gt_bins, "all_corners": corners}
        tmp = path.with_suffix(".tmp")
        with open(tmp, "wb") as fh:
            pickle.dump(rec, fh, protocol=pickle.HIGHEST_PROTOCOL)
        tmp.replace(path)
        print(f"{n}/{len(items)} {item.stem} {time.perf_counter() - t0:.0f}s", file=sys.stderr, flush=True)
    (args.out / "index.json").write_text(json.dumps(
        {"data": str(args.data), "detector": args.detector, "stems": [it.stem for it in items]}) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
