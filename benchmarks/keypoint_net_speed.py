"""Speed of keypoint network v2 (EfficientNet-Lite0 + FPN) against today's network, same process.

Both run through ``KeypointDetector.heatmaps`` (letterbox, network, sigmoid) plus peak
extraction on 320x240 images, and as bare forward passes: today's shipped network on its
160x120 input, v2 on the full 320x240 input (both give 40x30 maps); v2 with its default
TensorFlow "same" padding and, beside it, with symmetric stride-2 padding. They are timed in
alternation, one repetition of each in turn, so a machine whose load changes during the run
slows both alike; reported are the medians over ``--n`` repetitions, their ratio and the
median of the per-repetition ratios. Target for v2: under 60 ms per 320x240 image on 2 cores.

Speed does not depend on the weights' values, so v2 is timed untrained (no extra needed).

Usage::

    python benchmarks/keypoint_net_speed.py [--n 30] [--threads 2] [--json OUT.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import numpy as np
import torch


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=30, help="repetitions (medians are reported)")
    ap.add_argument("--threads", type=int, default=2, help="torch threads (default 2)")
    ap.add_argument("--batch", type=int, default=1, help="images per call (default 1)")
    ap.add_argument("--json", help="also write the figures here")
    args = ap.parse_args(argv)

    from seethrough_pgm.keypoints.detector import KeypointDetector
    from seethrough_pgm.keypoints.model import KeypointNet, count_parameters
    from seethrough_pgm.keypoints.model_v2 import EfficientKeypointConfig, EfficientKeypointNet

    torch.set_num_threads(args.threads)
    old = KeypointDetector.load_default()
    classes = old.config.classes  # serve the same classes (chair + table, 16 channels)
    torch.manual_seed(0)
    new = KeypointDetector(EfficientKeypointNet(EfficientKeypointConfig(classes=classes)))
    sym = KeypointDetector(EfficientKeypointNet(EfficientKeypointConfig(classes=classes,
                                                                        padding="symmetric")))
    rng = np.random.default_rng(0)
    imgs = [rng.integers(0, 255, (240, 320, 3), dtype=np.uint8) for _ in range(args.batch)]
    arg = imgs[0] if args.batch == 1 else imgs

    def full(det):
        return lambda: det.peaks(det.heatmaps(arg))

    def net_only(det):
        iw, ih = det.config.input_size
        x = KeypointNet.normalise(torch.zeros(args.batch, 3, ih, iw, dtype=torch.uint8))
        x = x.contiguous(memory_format=torch.channels_last)

        def f():
            with torch.no_grad():
                det.model(x)

        return f

    cases = {"detector": (full(old), full(new), full(sym)),
             "network": (net_only(old), net_only(new), net_only(sym))}
    load0 = os.getloadavg()
    res = {}
    for name, (fo, fn, ft) in cases.items():
        fo(), fn(), ft(), fo(), fn(), ft()  # warm-up
        to, tn, tt = [], [], []
        for _ in range(args.n):
            for f, acc in ((fo, to), (fn, tn), (ft, tt)):
                t = time.perf_counter()
                f()
                acc.append(time.perf_counter() - t)
        to_, tn_, tt_ = (np.array(a) / args.batch for a in (to, tn, tt))
        res[name] = {
            "today_ms": round(float(np.median(to_)) * 1e3, 2),
            "v2_ms": round(float(np.median(tn_)) * 1e3, 2),
            "ratio_of_medians": round(float(np.median(tn_) / np.median(to_)), 3),
            "median_ratio": round(float(np.median(tn_ / to_)), 3),
            "v2_ms_min": round(float(tn_.min()) * 1e3, 2),
            "today_ms_min": round(float(to_.min()) * 1e3, 2),
            "v2_symmetric_padding_ms": round(float(np.median(tt_)) * 1e3, 2),
            "v2_symmetric_padding_median_ratio": round(float(np.median(tt_ / to_)), 3),
        }
    out = {
        "benchmark": "keypoint_net_speed",
        "image": "320x240 RGB, random",
        "threads": args.threads,
        "batch": args.batch,
        "n": args.n,
        "today": {"arch": "keypointnet", "input_size": list(old.config.input_size),
                  "stride": old.config.stride, "parameters": count_parameters(old.model)},
        "v2": {"arch": new.config.arch, "input_size": list(new.config.input_size),
               "stride": new.config.stride, "padding": new.config.padding,
               "parameters": count_parameters(new.model)},
        "v2_symmetric_padding": {"padding": "symmetric", "note": "the same network with "
                                 "symmetric stride-2 padding (no padded copies)"},
        "target_ms": 60.0,
        "results": res,
        "loadavg_before": [round(v, 2) for v in load0],
        "loadavg_after": [round(v, 2) for v in os.getloadavg()],
        "cpu_count": os.cpu_count(),
        "machine": platform.machine(),
        "torch": torch.__version__,
        "caveat": "absolute times are of a machine shared with other jobs at the load average "
                  "given; the ratio (same process, alternated repetitions) is the figure to use",
    }
    print(json.dumps(out, indent=1))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
            f.write("\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
