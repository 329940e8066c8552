""":func:`plot_estimate`: the segments and horizon of an estimate drawn on its image.

Part of :mod:`seethrough_pgm.camera_estimation` (which re-exports its names).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from seethrough_pgm.camera_estimation.result import CameraEstimate
from seethrough_pgm.images import read_image

# ----------------------------------------------------------------------------- figure
_COLOURS = ("tab:blue", "tab:red", "tab:green")


def plot_estimate(image: Any, estimate: CameraEstimate, ax: Any = None, *,
                  title: str | None = None) -> Any:
    """Draw the image, its segments coloured by vanishing direction and the horizon line.

    Parameters
    ----------
    image : array or PIL image or path
        The image the estimate came from.
    estimate : CameraEstimate
        From :func:`estimate_camera`.
    ax : matplotlib Axes, optional
        Where to draw; default a new figure.
    title : str, optional
        Axes title; default the pitch, roll, field of view and confidence.

    Returns
    -------
    matplotlib Axes
        ``ax.figure.savefig(path)`` writes it.
    """
    if ax is None:  # a bare Figure: no pyplot state, works under any backend
        from matplotlib.figure import Figure

        ax = Figure(figsize=(6.4, 4.8)).add_subplot()
    if isinstance(image, (str, Path)):
        img = read_image(image)[0]
    else:
        img = np.asarray(image)
    W, H = estimate.camera.width, estimate.camera.height
    ax.imshow(img, cmap="gray" if img.ndim == 2 else None, extent=(-0.5, W - 0.5, H - 0.5, -0.5))
    segs, labels = estimate.segments, estimate.labels
    names = ("vertical", "horizontal 1", "horizontal 2")
    out = labels < 0
    if out.any():
        ax.plot(segs[out][:, [0, 2]].T, segs[out][:, [1, 3]].T, color="0.6", lw=0.8, alpha=0.8)
    for k in range(3):
        s = segs[labels == k]
        if len(s):
            ax.plot(s[:, [0, 2]].T, s[:, [1, 3]].T, color=_COLOURS[k], lw=1.6)
            ax.plot([], [], color=_COLOURS[k], lw=1.6, label=f"{names[k]} ({len(s)})")
    a, b, c = estimate.horizon
    if abs(b) > 1e-9:
        xs = np.array([-0.5, W - 0.5])
        ax.plot(xs, -(a * xs + c) / b, color="yellow", lw=1.5, ls="--", label="horizon")
    ax.set_xlim(-0.5, W - 0.5)
    ax.set_ylim(H - 0.5, -0.5)
    ax.set_xticks([])
    ax.set_yticks([])
    if title is None:
        title = (f"pitch {estimate.pitch_deg:.1f}, roll {estimate.roll_deg:.1f}, "
                 f"hfov {estimate.fov_deg:.1f} deg, conf {estimate.confidence:.2f}"
                 + (" (fallback)" if estimate.fallback else "")
                 + ("" if estimate.focal_estimated or estimate.fallback
                    else f" (f: {estimate.focal_source})"))
    ax.set_title(title, fontsize=8)
    ax.legend(loc="lower right", fontsize=6, framealpha=0.7)
    return ax
