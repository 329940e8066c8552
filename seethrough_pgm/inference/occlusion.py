"""Occlusion-aware evidence: which of a candidate's keypoints objects in front of it hide.

A chair behind a selected chair (or table) shows only part of itself, so the detector's maps
hold no evidence at its hidden keypoints; the paper's unary ``|n (.) m|_F / |n (.) n|_F`` charges
it for them all the same. With ``InferenceConfig.occlusion_aware`` the rounds after the first
(see :mod:`seethrough_pgm.inference.rounds`) take the ratio over the keypoints the fixed objects
(the ones selected in earlier rounds, of any class) leave visible.

Occluder model: a fixed object is its ground-aligned 3D box (:attr:`Candidates.boxes`, tight
around its fitted keypoints). Keypoint k of candidate i is hidden by box f when the segment from
the camera centre to the keypoint passes through f and leaves it before reaching the keypoint:
the box lies wholly between the camera and the keypoint along that ray (a keypoint inside a box,
e.g. a chair's seat under a table's top, is not counted as hidden by it; candidates overlapping
a fixed box of their own class are dropped before the unaries anyway). This is the same box ray
test the occlusion measure of the evaluation uses (``synth.occlusion``), per keypoint.

A candidate with fewer than ``occlusion_min_visible`` counted keypoints left (visible, on the
map) is scored over all its keypoints as before, so hiding a candidate entirely never makes it
free.

Examples
--------
>>> import numpy as np
>>> box = np.array([[0.0, 2.0, 0.3, 0.3, 0.0, 0.0, 1.0]])        # a 0.6 m cube 2 m ahead
>>> pts = np.array([[[0.0, 0.5, 4.0], [1.5, 0.5, 4.0]]])          # behind it / beside it
>>> hidden_by_boxes(pts, np.array([0.0, 0.5, 0.0]), box).tolist()
[[True, False]]
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from seethrough_pgm.world.boxes import overlap_fraction

__all__ = ["claimed_keypoints", "hidden_by_boxes", "masked_ratio", "pair_terms", "visible_mask"]


def hidden_by_boxes(points: np.ndarray, center: np.ndarray, boxes: np.ndarray,
                    tol: float = 1e-9, per_box: bool = False) -> np.ndarray:
    """Whether each point is hidden from ``center`` by one of ``boxes``.

    Parameters
    ----------
    points : array [..., 3]
        World points (NaN: absent, never hidden).
    center : array [3]
        Camera centre (world).
    boxes : array [F, 7]
        Ground-aligned boxes ``(cx, cz, hx, hz, yaw, y_min, y_max)``
        (:mod:`seethrough_pgm.world.boxes`).
    tol : float
        Slack on the segment parameter: a box must be left before ``t = 1 - tol`` (the point)
        and entered after ``t = tol`` (the camera).
    per_box : bool
        Return which box hides each point, ``[..., F]``, instead of whether any does.

    Returns
    -------
    bool array [...] (``[..., F]`` with ``per_box``): True where the segment camera -> point
    crosses a whole box first.
    """
    P = np.asarray(points, float)
    shape = P.shape[:-1]
    P = P.reshape(-1, 3)
    b = np.asarray(boxes, float).reshape(-1, 7)
    if len(P) == 0 or len(b) == 0:
        return np.zeros(shape + ((len(b),) if per_box else ()), bool)
    C = np.asarray(center, float).reshape(3)
    c, s = np.cos(b[:, 4]), np.sin(b[:, 4])
    # world -> box frame: local = R_y(yaw).T (X - centre); R_y(t) = [[c,0,s],[0,1,0],[-s,0,c]]
    lo = np.stack([-b[:, 2], b[:, 5], -b[:, 3]], 1)  # [F, 3]
    hi = np.stack([b[:, 2], b[:, 6], b[:, 3]], 1)

    def local(X):  # X [M, 3] -> [M, F, 3]
        dx = X[:, None, 0] - b[None, :, 0]
        dz = X[:, None, 2] - b[None, :, 1]
        y = np.broadcast_to(X[:, None, 1], dx.shape)
        return np.stack([c * dx - s * dz, y, s * dx + c * dz], -1)

    o = local(C[None])  # [1, F, 3]
    d = local(P) - o  # [M, F, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (lo - o) / d
        t2 = (hi - o) / d
    # fmin / fmax skip NaN (0 / 0: the segment lies in a slab's face plane)
    t_in = np.nanmax(np.fmin(t1, t2), -1)
    t_out = np.nanmin(np.fmax(t1, t2), -1)
    hit = (t_in <= t_out) & (t_in > tol) & (t_out < 1.0 - tol)
    hit &= np.isfinite(P).all(-1)[:, None]
    return hit.reshape(shape + (len(b),)) if per_box else hit.any(-1).reshape(shape)


def claimed_keypoints(uv: np.ndarray, depth: np.ndarray, fixed_uv: np.ndarray,
                      fixed_depth: np.ndarray, radius: float) -> np.ndarray:
    """Candidate keypoints that fall on the same keypoint of a fixed object nearer the camera.

    The detector's response there is the fixed object's (it is in front: a keypoint of an object
    behind it at that pixel would be hidden), so it is no evidence for the candidate.

    Parameters
    ----------
    uv, depth : arrays [N, K, 2], [N, K]
        Candidates' projected keypoints and their camera depths.
    fixed_uv, fixed_depth : arrays [F, K, 2], [F, K]
        The fixed objects' (same class, same keypoint order).
    radius : float
        Image pixels.

    Returns
    -------
    bool array [N, K]
    """
    uv, fixed_uv = np.asarray(uv, float), np.asarray(fixed_uv, float)
    N, K = uv.shape[:2]
    if N == 0 or len(fixed_uv) == 0 or radius <= 0:
        return np.zeros((N, K), bool)
    d = np.hypot(*(uv[:, None] - fixed_uv[None]).transpose(3, 0, 1, 2))  # [N, F, K]
    with np.errstate(invalid="ignore"):
        near = (d < radius) & (np.asarray(fixed_depth)[None] < np.asarray(depth)[:, None])
    return near.any(1)


def visible_mask(keypoints_3d: np.ndarray, uv: np.ndarray, camera, occluders: np.ndarray,
                 min_visible: int, claimed: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Keypoints a candidate's unary counts under occlusion-aware evidence.

    Parameters
    ----------
    keypoints_3d : array [N, K, 3]
        Candidates' keypoints (world).
    uv : array [N, K, 2]
        Their projections (image pixels; NaN behind the camera).
    camera : seethrough_pgm.world.camera.Camera
    occluders : array [F, 7]
        Boxes of the objects fixed in front (any class).
    min_visible : int
        A candidate with fewer counted keypoints (not hidden, not claimed, inside the image)
        keeps all of them (its ratio is the ordinary one, claimed keypoints without evidence).
    claimed : bool array [N, K], optional
        Keypoints on a fixed object's own (:func:`claimed_keypoints`): always counted (with no
        evidence, which the caller applies), never dropped.

    Returns
    -------
    mask : bool array [N, K]
        Keypoints to count (all True for a candidate that falls back).
    hidden : bool array [N, K]
        Keypoints hidden by an occluder (whether or not the candidate fell back).
    """
    kp = np.asarray(keypoints_3d, float)
    N, K = kp.shape[:2]
    hidden = hidden_by_boxes(kp, camera.center, occluders) if len(occluders) else np.zeros((N, K), bool)
    cl = np.zeros((N, K), bool) if claimed is None else np.asarray(claimed, bool)
    counted = camera.in_image(uv) & ~hidden & ~cl
    ok = counted.sum(1) >= int(min_visible)
    mask = np.where(ok[:, None], ~hidden | cl, True)
    return mask, hidden


def masked_ratio(a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> np.ndarray:
    num, den = np.sum(np.where(mask, a, 0.0), -1), np.sum(np.where(mask, b, 0.0), -1)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(den > 0, np.sqrt(num / np.where(den > 0, den, 1.0)), 0.0)


def pair_terms(blocks: Sequence, terms: Sequence, masks: Sequence, uvs: Sequence, camera,
               config) -> tuple[np.ndarray, np.ndarray]:
    """Occlusion within a round: pairwise energies between a candidate and one in front of it.

    When candidates i and j are both selected and j's box hides some of i's counted keypoints,
    i's unary becomes the one over the keypoints j leaves visible; the pair term is the change,
    ``w_unary * (-logit(x_i|j) + logit(x_i))`` on ``(1, 1)`` (0 elsewhere). Pairs whose boxes
    overlap (``exclusion_overlap``) get none (one class: they exclude each other), nor pairs
    that would leave i fewer than ``occlusion_min_visible`` counted keypoints. Pair-additive: a
    keypoint hidden by two selected objects is discounted twice (the graph has pairwise factors
    only).

    Parameters
    ----------
    blocks : sequence of Candidates
        The round's candidates, one block per class (variables numbered block after block).
    terms : sequence of (a, b) arrays [N_b, K_b]
        Per-keypoint window sums of each block (:func:`seethrough_pgm.inference.graph.unary_terms`).
    masks : sequence of bool arrays [N_b, K_b]
        Keypoints each candidate counts already (after the fixed objects).
    uvs : sequence of arrays [N_b, K_b, 2]
        Projected keypoints.
    camera : Camera
    config : InferenceConfig

    Returns
    -------
    edges : int array [E, 2]
        ``(behind, in front)`` variable pairs.
    energies : array [E]
        The pair's energy when both are selected.
    """
    sizes = [len(b) for b in blocks]
    offs = np.cumsum([0] + sizes)
    if offs[-1] == 0:
        return np.zeros((0, 2), np.int64), np.zeros(0)
    boxes = np.concatenate([b.boxes for b in blocks if len(b)])
    edges, energies = [], []
    eps = config.eps_unary
    overlap = None
    for bi, blk in enumerate(blocks):
        if not len(blk):
            continue
        a, b = terms[bi]
        m0 = np.asarray(masks[bi], bool)
        H = hidden_by_boxes(blk.keypoints_3d, camera.center, boxes, per_box=True)  # [N, K, n]
        H &= m0[..., None]
        H[np.arange(len(blk)), :, offs[bi] + np.arange(len(blk))] = False
        ii, jj = np.nonzero(H.any(1))
        if not len(ii):
            continue
        if overlap is None:
            overlap = overlap_fraction(boxes, boxes)  # [n, n], once
        ov = overlap[offs[bi] + ii, jj]
        mask = m0[ii] & ~H[ii, :, jj]
        ok = ((mask & camera.in_image(uvs[bi])[ii]).sum(1) >= config.occlusion_min_visible) \
            & (ov <= config.exclusion_overlap)
        x0 = np.clip(masked_ratio(a[ii], b[ii], m0[ii]), eps, 1 - eps)
        x1 = np.clip(masked_ratio(a[ii], b[ii], mask), eps, 1 - eps)
        e = config.w_unary * (np.log1p(-x1) - np.log(x1) - np.log1p(-x0) + np.log(x0))
        ok &= e != 0
        edges.append(np.stack([offs[bi] + ii[ok], jj[ok]], 1))
        energies.append(e[ok])
    if not edges:
        return np.zeros((0, 2), np.int64), np.zeros(0)
    return np.concatenate(edges).astype(np.int64), np.concatenate(energies)
