"""``seethrough synth``: write a synthetic dataset (images, annotations, depth, masks, manifest).

Examples::

    seethrough synth --n 1000 --seed 0 --out data/train --split train
    seethrough synth --n 300 --seed 0 --out data/test --split test       # stratified, all families
    seethrough synth --n 20000 --seed 0 --out data/layouts --layouts-only  # pair-prior database
    seethrough synth --scenes my_rooms/ --out data/mine     # NAME.scene.json + NAME.camera.json

Crash-safe: a killed run, started again with the same arguments, resumes and gives the same
bytes; started with other arguments it replaces the dataset an earlier synth wrote there (see
``seethrough_pgm.synth.dataset``).
"""

from __future__ import annotations

import argparse

from seethrough_pgm.cli import CLIError, _checks

NAME = "synth"
HELP = "write a synthetic dataset: images, annotations, depth, masks and a manifest"


def parse_size(text: str) -> tuple[int, int]:
    """``"320x240"`` -> ``(320, 240)``; raises CLIError naming the flag."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise CLIError(f"--size: expected WxH such as 320x240, got {text!r}") from None
    if w < 8 or h < 8 or w > 8192 or h > 8192:
        raise CLIError(f"--size: width and height must be in [8, 8192], got {text!r}")
    return w, h


def _dataset_size(text: str) -> tuple[int, int]:
    """:func:`parse_size`, within the image caps the commands that read a dataset apply
    (:mod:`seethrough_pgm.images`: sides of at least 16 px, at most 10:1)."""
    from seethrough_pgm.images import MAX_ASPECT, MIN_IMAGE_SIDE

    w, h = parse_size(text)
    if min(w, h) < MIN_IMAGE_SIDE:
        raise CLIError(f"--size: each side must be at least {MIN_IMAGE_SIDE} px (the smallest image "
                       f"evaluate and train-keypoints read), got {text!r}")
    if max(w, h) > MAX_ASPECT * min(w, h):
        raise CLIError(f"--size: the longer side may be at most {MAX_ASPECT:g} times the shorter, "
                       f"got {text!r}")
    return w, h


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--n", type=int, help="number of images (or layouts); required unless --scenes")
    parser.add_argument("--scenes", metavar="DIR",
                        help="render your own scenes instead of generated ones: each NAME.scene.json "
                             "with its NAME.camera.json (docs/schema.md) becomes one image of the "
                             "dataset, in name order (--seed, --size, --plain apply)")
    parser.add_argument("--seed", type=int, default=0, help="dataset seed (default 0)")
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder")
    parser.add_argument("--size", metavar="WxH",
                        help="image size (default 320x240; with --scenes each camera's own)")
    parser.add_argument("--layouts", nargs="+", metavar="FAMILY",
                        help="layout families to draw from (default: all but the held-out one; "
                             "all for --split test)")
    parser.add_argument("--split", default="none", choices=["none", "train", "val", "test"],
                        help="split: disjoint image seeds and model pools; test is stratified by "
                             "occlusion bin and includes the held-out family")
    parser.add_argument("--bin-quota", type=int, metavar="N",
                        help="chairs wanted per occlusion bin when stratifying (default 2n)")
    parser.add_argument("--no-stratify", action="store_true", help="do not stratify the test split")
    parser.add_argument("--plain", action="store_true", help="no domain randomisation")
    parser.add_argument("--generator", default="synth-1", choices=["synth-1", "synth-2"],
                        help="generator version (default synth-1, the benchmark's; synth-2 adds "
                             "clutter, chair-free rooms, textures, lights and camera effects)")
    parser.add_argument("--layouts-only", action="store_true",
                        help="write only layouts (scenes.jsonl), fast, for learning pair priors")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from seethrough_pgm.synth.dataset import _SEED_STRIDE
    from seethrough_pgm.synth.scenes import FAMILIES, HELD_OUT_FAMILY

    if args.scenes is not None:
        return _run_scenes(args)
    if args.n is None:
        raise CLIError("--n: required (the number of images or layouts), unless --scenes DIR")
    # Every argument and the output folder are checked before the first scene is drawn.
    _checks.int_in(args.n, "--n", 1, None if args.layouts_only else _SEED_STRIDE)
    _checks.int_in(args.seed, "--seed", 0, 2**63 - 1)
    if args.bin_quota is not None:
        _checks.int_in(args.bin_quota, "--bin-quota", 1)
    fams = None
    if args.layouts is not None:
        fams = [f.strip() for item in args.layouts for f in item.split(",") if f.strip()]
        if not fams:
            raise CLIError(f"--layouts: no family given (got {' '.join(args.layouts)!r}); "
                           f"known: {', '.join(FAMILIES)}")
        bad = [f for f in fams if f not in FAMILIES]
        if bad:
            raise CLIError(f"--layouts: unknown family {bad[0]!r}; known: {', '.join(FAMILIES)}")
        if args.split in ("train", "val") and HELD_OUT_FAMILY in fams:
            raise CLIError(f"--layouts: the held-out family {HELD_OUT_FAMILY!r} may appear only in "
                           "--split test")
    size = None if args.layouts_only else _dataset_size("320x240" if args.size is None else args.size)
    out = _checks.out_folder(args.out)
    if args.layouts_only:
        from seethrough_pgm.synth.dataset import write_layouts

        if fams and HELD_OUT_FAMILY in fams:
            print(f"note: including the held-out family {HELD_OUT_FAMILY!r} in a layout database")
        m = write_layouts(out, args.n, seed=args.seed, families=fams, progress=not args.quiet)
        print(f"wrote {m['n']} layouts to {out / 'scenes.jsonl'} ({m['scenes_per_layout']})")
        return 0
    from seethrough_pgm.synth.dataset import write_dataset

    try:
        m = write_dataset(out, args.n, seed=args.seed, size=size, families=fams, split=args.split,
                          stratify=False if args.no_stratify else None, bin_quota=args.bin_quota,
                          randomize=not args.plain, progress=not args.quiet, log=print,
                          generator=args.generator)
    except FileExistsError as exc:
        raise CLIError(f"--out: {exc}") from None
    print(f"wrote {m['n']} images to {out} (chairs per occlusion bin: {m['chairs_per_bin']}; "
          f"{m['candidates_rendered']} rendered)")
    return 0


#: Flags of generated data that ``--scenes`` does not take (flag, its value when not given).
_NOT_WITH_SCENES = (("--n", "n", None), ("--layouts", "layouts", None), ("--split", "split", "none"),
                    ("--bin-quota", "bin_quota", None), ("--no-stratify", "no_stratify", False),
                    ("--generator", "generator", "synth-1"), ("--layouts-only", "layouts_only", False))


def _run_scenes(args: argparse.Namespace) -> int:
    """``--scenes DIR``: the user's scenes, rendered into a dataset like a generated one."""
    from seethrough_pgm.synth.dataset import write_scenes

    for flag, key, unset in _NOT_WITH_SCENES:
        if getattr(args, key) != unset:
            raise CLIError(f"{flag}: not with --scenes (the folder's scenes are the images; "
                           "--seed, --size and --plain apply)")
    _checks.int_in(args.seed, "--seed", 0, 2**63 - 1)
    size = None if args.size is None else _dataset_size(args.size)
    out = _checks.out_folder(args.out)
    try:
        m = write_scenes(out, args.scenes, seed=args.seed, size=size, randomize=not args.plain,
                         progress=not args.quiet, log=print)
    except FileExistsError as exc:
        raise CLIError(f"--out: {exc}") from None
    except ValueError as exc:  # a bad folder or file, named (SchemaError is a ValueError)
        raise CLIError(f"--scenes: {exc}") from None
    print(f"wrote {m['n']} images of the scenes in {args.scenes} to {out} "
          f"(chairs per occlusion bin: {m['chairs_per_bin']})")
    return 0
