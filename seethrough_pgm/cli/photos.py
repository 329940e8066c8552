"""``seethrough evaluate --data PHOTOS``: the real-photo benchmark.

``PHOTOS`` is a folder of photo folders (``img.jpg``, ``detections.json``, optional
``cam_K.txt``; see :mod:`seethrough_pgm.evaluation.photos`), read in place. Each method runs on
each photo exactly as ``seethrough run IMG [--intrinsics cam_K.txt] --method M`` does (camera
and eye height estimated where not given), into ``REPORT_DIR/cache/<method>/<photo>/``; a rerun
reuses a folder whose ``run_key`` (the photo's bytes, intrinsics, method, configuration,
weights) is unchanged. Writes ``REPORT_DIR/metrics.json`` (per method: IoU2D precision, recall
and F1 at 0.5 and 0.3, phantoms per chair-free photo, per-photo counts), ``table.md``,
``gallery/<method>/<photo>.png`` (the overlay with the photo's chair boxes in yellow and the
method's chair boxes in red) and ``gallery.png`` (every photo, one column per method).
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw
from tqdm import tqdm

from seethrough_pgm.atomic import write_text
from seethrough_pgm.cli import CLIError, _checks
from seethrough_pgm.cli import run as run_cmd
from seethrough_pgm.evaluation.photos import (
    THRESHOLDS,
    is_photo_folder,
    mockup_boxes,
    photo_items,
    photo_scores,
    photos_digest,
    summarise,
)
from seethrough_pgm.world.mockup import SceneMockup

__all__ = ["is_photo_folder", "evaluate_photos"]

THUMB_W = 240


def _run_args(args, method: str, out: Path) -> argparse.Namespace:
    p = argparse.ArgumentParser(add_help=False)
    run_cmd.add_arguments(p)
    argv = ["IMAGE", "--out", str(out), "--method", method]
    if args.config:
        argv += ["--config", args.config]
    if args.keypoints:
        argv += ["--weights", args.keypoints]
    if m_has_unaries(method) and getattr(args, "evidence", "none") != "none":
        argv += ["--evidence", args.evidence]
        if getattr(args, "fusion", None):
            argv += ["--fusion", args.fusion]
    return p.parse_args(argv)


def m_has_unaries(method: str) -> bool:
    """The SeeThrough variants (not the baselines) take ``--evidence``."""
    return method not in ("detector", "exemplar")


def _refuse_unsupported(args) -> None:
    if args.detector != "shipped":
        raise CLIError(f"--detector {args.detector}: photos have no annotations to simulate maps from")
    for flag, value, default in (("--baseline-weights", args.baseline_weights, []),
                                 ("--shard", args.shard, "0/1"), ("--scheduler", args.scheduler, None),
                                 ("--minutes", args.minutes, None)):
        if value != default:
            raise CLIError(f"{flag} {value!r}: not supported with a photo folder")
    if args.keypoints and not Path(args.keypoints).is_file():
        raise CLIError(f"--keypoints: no weights file {args.keypoints!r}")


def _draw(overlay: Path, truth: np.ndarray, pred: np.ndarray, path: Path) -> Image.Image:
    im = Image.open(overlay).convert("RGB")
    d = ImageDraw.Draw(im)
    for b in truth:
        d.rectangle([float(v) for v in b], outline=(255, 210, 0), width=3)
    for b in pred:
        d.rectangle([float(v) for v in b], outline=(230, 40, 40), width=2)
    path.parent.mkdir(parents=True, exist_ok=True)
    im.save(path)
    return im


def _contact_sheet(cells: dict[str, dict[str, Image.Image]], methods: list[str], path: Path) -> None:
    stems = sorted({s for m in cells.values() for s in m})
    if not stems:
        return
    th = max(int(round(THUMB_W * im.height / im.width)) for m in cells.values() for im in m.values())
    head = 18
    sheet = Image.new("RGB", (THUMB_W * len(methods), head + th * len(stems)), "white")
    d = ImageDraw.Draw(sheet)
    for j, m in enumerate(methods):
        d.text((j * THUMB_W + 4, 3), m, fill="black")
        for i, s in enumerate(stems):
            im = cells.get(m, {}).get(s)
            if im is None:
                continue
            t = im.resize((THUMB_W, int(round(THUMB_W * im.height / im.width))), Image.BILINEAR)
            sheet.paste(t, (j * THUMB_W, head + i * th))
            d.text((j * THUMB_W + 4, head + i * th + 3), s, fill="yellow")
    sheet.save(path)


def _table(metrics: dict) -> str:
    cols = [f"{k}@{t:g}" for t in THRESHOLDS for k in ("recall", "precision", "F1")]
    lines = ["| method | " + " | ".join(cols) + " | phantoms / chair-free photo | failed |",
             "|---|" + "---|" * (len(cols) + 2)]
    for m, r in metrics["methods"].items():
        vals = [r[f"iou2d@{t:g}"][k] for t in THRESHOLDS for k in ("recall", "precision", "f1")]
        ph = r["phantoms_per_chair_free_photo"]
        lines.append(f"| {m} | " + " | ".join(f"{v:.3f}" for v in vals)
                     + f" | {'-' if ph is None else f'{ph:.2f}'} | {len(r['errors'])} |")
    return "\n".join(lines) + "\n"


def evaluate_photos(args: argparse.Namespace, methods: list[str]) -> int:
    """Run and score ``methods`` on the photo folder ``args.data`` (see the module docstring);
    0 when every photo ran, 1 while any failed."""
    _refuse_unsupported(args)
    try:
        items = photo_items(args.data)
    except FileNotFoundError as exc:
        raise CLIError(f"--data: {exc}") from None
    if args.limit is not None:
        items = items[: _checks.int_in(args.limit, "--limit", 1)]
    truth = {}
    for it in items:
        try:
            truth[it.stem] = it.boxes()
        except ValueError as exc:
            raise CLIError(f"--data: {exc}") from None
        _checks.check_image(it.image)
        if it.intrinsics is not None:
            _checks.intrinsics_file(str(it.intrinsics), str(it.intrinsics))
    out = _checks.out_folder(args.out)
    cache = _checks.out_folder(args.cache, "--cache") if args.cache else out
    metrics = {"data": str(Path(args.data).resolve()), "kind": "photos",
               "photos_sha256": photos_digest(items), "photos": [it.stem for it in items],
               "evidence": args.evidence, "methods": {}}
    cells: dict[str, dict[str, Image.Image]] = {}
    failed = False
    for m in methods:
        base = _run_args(args, m, cache)
        ctx = None
        rows, errors = {}, {}
        for it in _progress(items, m, args.quiet):
            final = cache / "cache" / m / it.stem
            rargs = copy.copy(base)
            rargs.images = [str(it.image)]
            rargs.intrinsics = str(it.intrinsics) if it.intrinsics is not None else None
            if not args.report_only:
                if ctx is None:
                    ctx = run_cmd._models(base, cache)  # loads the method once
                key = run_cmd.run_key(rargs, ctx["cfg"], it.image)
                if not run_cmd.already_done(final, key):
                    final.parent.mkdir(parents=True, exist_ok=True)
                    K = (_checks.intrinsics_file(rargs.intrinsics, rargs.intrinsics)
                         if rargs.intrinsics else None)
                    try:
                        run_cmd.process_image(dict(ctx, args=rargs, K=K, many=False, out=final),
                                              it.image, key)
                    except Exception as exc:  # one bad photo is reported, the rest still run
                        errors[it.stem] = f"{type(exc).__name__}: {exc}"
                        continue
            if not (final / "mockup.json").is_file():
                if args.report_only:
                    errors[it.stem] = "not cached"
                continue
            try:
                mk = SceneMockup.load(final / "mockup.json")
            except ValueError as exc:  # SchemaError: a folder damaged since it was written
                errors[it.stem] = f"{final / 'mockup.json'}: {exc}"
                continue
            pred = mockup_boxes(mk, mk.camera)
            rows[it.stem] = photo_scores(pred, truth[it.stem])
            cells.setdefault(m, {})[it.stem] = _draw(
                final / "overlay.png", truth[it.stem], pred, out / "gallery" / m / f"{it.stem}.png")
        metrics["methods"][m] = {**summarise(rows), "errors": errors, "per_photo": rows}
        failed |= bool(errors)
        for stem, err in errors.items():
            print(f"{m} {stem}: {err}", file=sys.stderr)
    write_text(out / "metrics.json", json.dumps(metrics, indent=1, sort_keys=True))
    write_text(out / "table.md", _table(metrics))
    _contact_sheet(cells, methods, out / "gallery.png")
    print(_table(metrics), end="")
    print(f"report: {out}")
    return 1 if failed else 0


def _progress(items, method: str, quiet: bool):
    if quiet:
        return items
    return tqdm(items, desc=f"evaluate {method}", unit="photo")
