"""Direct-detection baseline (``detector``, the paper's FasterRCNN3D): CenterNet on our renders.

A CNN trained from scratch on the same renders and with the same kind of budget as the
keypoint network predicts, per chair, its 2D (amodal) box centre as a heatmap peak, the box's
size, the sub-cell offset of the centre, and the observation angle ``alpha`` (azimuth relative
to the viewing ray, see :mod:`seethrough_pgm.baselines.lift`) as 12 bins plus a residual per
bin. The backbone is the keypoint network's own (:class:`~seethrough_pgm.keypoints.model.
KeypointNet`'s residual encoder and FPN decoder at stride 4, its 1-channel head serving as the
centre heatmap); the heads are CenterNet's (3x3 conv, ReLU, 1x1 conv). Training reuses the
keypoint training's augmentation (zoom, shift, flip, colour, blur, noise, JPEG; a flip
negates ``alpha``), its quality focal loss (on the centre heatmap) and its EMA / AdamW /
warm-up + cosine recipe.

Each detection is lifted to 3D with the camera and the chair template: the world azimuth is
``alpha`` plus the azimuth of the ray through the box centre, and the floor position and
scale of one mean-shape model (the shipped weights: :data:`SHIPPED_LIFT_MODEL`; otherwise the
database model whose keypoints lie nearest the template mean) are
the least-squares fit of its projected box to the detected box (:func:`~seethrough_pgm.
baselines.lift.fit_box`).

>>> det = CenterNetDetector.load_default()              # doctest: +SKIP
>>> mockup = det.predict(image, camera)                 # doctest: +SKIP
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch
from PIL import Image

# The network, data and loss (centernet) and the training (detector_train) live beside this
# module; their names, private helpers included, stay importable from here.
from seethrough_pgm.baselines.centernet import (  # noqa: F401
    DENSE_MIN,
    CenterNet,
    DetectionData,
    DetectorConfig,
    _annotation_boxes,
    _gather,
    _head,
    _normalise,
    _to_map,
    decode,
    detection_loss,
    detection_targets,
    load_detection_data,
)
from seethrough_pgm.baselines.detector_train import (  # noqa: F401
    DetectorTrainConfig,
    _dataset_seeds,
    _match_2d,
    _plain,
    evaluate_2d,
    save_weights,
    train_detector,
)
from seethrough_pgm.baselines.lift import (  # noqa: F401 - lift_detections lived here
    hull_points,
    lift_detections,
    nms,
    world_azimuth,
)
from seethrough_pgm.keypoints.data import _letterbox
from seethrough_pgm.keypoints.detector import as_rgb_uint8, safe_torch_load
from seethrough_pgm.objects import ObjectClass
from seethrough_pgm.objects.models import model_from_id
from seethrough_pgm.paths import DATA_DIR

__all__ = [
    "DEFAULT_WEIGHTS",
    "DetectorConfig",
    "DetectorTrainConfig",
    "DetectionData",
    "CenterNet",
    "CenterNetDetector",
    "load_detection_data",
    "detection_targets",
    "detection_loss",
    "decode",
    "train_detector",
]

#: Shipped weights (``seethrough train-detector``; command and seed in the ``.json`` beside).
DEFAULT_WEIGHTS = DATA_DIR / "baselines" / "detector.pt"
#: The model the shipped weights lift every detection to, as evaluated in the study: the database
#: model nearest the mean of the chair template (then kept at 85% of the variance) in PCA space.
#: Pinned so that the baseline does not change when the shipped template does.
SHIPPED_LIFT_MODEL = "chair/four_leg_solid/1461111207"


# ------------------------------------------------------------------ inference
class CenterNetDetector:
    """The ``detector`` baseline: ``predict(image, camera) -> SceneMockup``.

    Parameters
    ----------
    model : CenterNet
        Trained network (put in eval mode).
    threshold : float
        Centre-heatmap threshold (default: the validation-chosen one in the weights' meta).
    object_class : ObjectClass, optional
        The class lifted to; default: the shipped chair class.
    lift_model : str, optional
        Id of the model every detection is lifted to (``objects.models.model_from_id``); default:
        the database model of ``object_class`` whose keypoints lie nearest the template mean.
        :meth:`load` takes it from the weights' meta (``"lift_model"``), and for the shipped
        weights it is :data:`SHIPPED_LIFT_MODEL`.
    fit_scale : bool
        Fit the scale with the position (prior sigma ``scale_sigma`` on ``log s``).
    nms_iou : float
        2D non-maximum suppression of the decoded boxes.
    meta : dict
    """

    name = "detector"

    def __init__(self, model: CenterNet, threshold: float = 0.3, object_class=None,
                 fit_scale: bool = True, scale_sigma: float = 0.1, nms_iou: float = 0.6,
                 max_detections: int = 30, meta: dict | None = None, lift_model: str | None = None) -> None:
        self.model = model.eval()
        self.config = model.config
        self.threshold = float(threshold)
        self.fit_scale = bool(fit_scale)
        self.scale_sigma = float(scale_sigma)
        self.nms_iou = float(nms_iou)
        self.max_detections = int(max_detections)
        self.meta = dict(meta or {})
        if object_class is None:
            object_class = ObjectClass.load(self.config.cls, priors=False)
        self.object_class = object_class
        if lift_model is None:
            tpl = object_class.template
            # nearest the mean in keypoint space (metres), not in PCA space: the pick then does
            # not depend on how many components the template keeps
            db = tpl.database_
            idx = int(np.argmin(np.linalg.norm((db - tpl.mean_).reshape(len(db), -1), axis=1)))
            ids = tpl.database_ids_ if getattr(tpl, "database_ids_", None) else object_class.model_ids
            lift_model = str(ids[idx])
        self.model_id = str(lift_model)
        self.mesh_model = model_from_id(self.model_id)
        self.hull = hull_points(self.mesh_model.vertices)

    @classmethod
    def load(cls, path: str | Path, **kwargs) -> CenterNetDetector:
        """Weights written by ``seethrough train-detector`` (or its checkpoint)."""
        p = Path(path)
        if not p.is_file():
            raise FileNotFoundError(f"{p}: no detector weights there")
        # weights_only: a crafted file must not run code while it is read
        blob = safe_torch_load(p, "detector weights file")
        if not isinstance(blob, dict) or not ({"config", "model_config"} & set(blob)):
            raise ValueError(f"{p}: not a detector weights file (no config)")
        try:
            config = DetectorConfig.from_dict(blob.get("config") or blob["model_config"])
            model = CenterNet(config)
            sd = blob.get("ema") or blob["model"]
            model.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in sd.items()})
            meta = dict(blob.get("meta", {}))
        except Exception as exc:  # noqa: BLE001 - a readable file of the wrong content
            raise ValueError(f"{p}: not a usable detector weights file ({type(exc).__name__}: "
                             f"{str(exc).splitlines()[0][:200] if str(exc) else ''})") from None
        kwargs.setdefault("threshold", float(meta.get("threshold", 0.3)))
        if "lift_model" in meta:
            kwargs.setdefault("lift_model", str(meta["lift_model"]))
        elif p.resolve() == DEFAULT_WEIGHTS.resolve():
            kwargs.setdefault("lift_model", SHIPPED_LIFT_MODEL)
        return cls(model, meta=meta, **kwargs)

    @classmethod
    def load_default(cls, **kwargs) -> CenterNetDetector:
        """The shipped weights (``seethrough_pgm/data/baselines/detector.pt``)."""
        if not DEFAULT_WEIGHTS.is_file():
            raise FileNotFoundError(f"shipped detector weights missing at {DEFAULT_WEIGHTS}; "
                                    "train them with `seethrough train-detector`")
        return cls.load(DEFAULT_WEIGHTS, **kwargs)

    @torch.no_grad()
    def detect(self, image) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(boxes [n, 4] in image pixels, scores [n], alpha [n])`` after NMS."""
        a = as_rgb_uint8(image)
        boxed, r, _ = _letterbox(Image.fromarray(a), self.config.input_size)
        x = torch.from_numpy(boxed).permute(2, 0, 1)[None]
        boxes, scores, alpha = decode(self.model(_normalise(x)), self.threshold, self.max_detections)[0]
        boxes = (boxes + 0.5) / r - 0.5
        keep = nms(boxes, scores, self.nms_iou)
        return boxes[keep], scores[keep], alpha[keep]

    def predict(self, image, camera):
        """The scene mockup of one image (``SeeThrough.predict``'s signature)."""
        img = as_rgb_uint8(image)
        H, W = img.shape[:2]
        if (W, H) != tuple(camera.size):
            raise ValueError(f"image is {W}x{H} but the camera is {camera.width}x{camera.height}")
        t = time.perf_counter()
        boxes, scores, alpha = self.detect(img)
        t_det = time.perf_counter() - t
        centres = 0.5 * (boxes[:, :2] + boxes[:, 2:])
        theta = world_azimuth(camera, centres, alpha) if len(boxes) else np.zeros(0)
        dets = [(boxes[i], float(scores[i]), float(theta[i]), self.mesh_model, self.hull)
                for i in range(len(boxes))]
        return lift_detections(dets, camera, self.object_class, method=self.name,
                               fit_scale=self.fit_scale, scale_sigma=self.scale_sigma,
                               timings={"detect": t_det},
                               info={"threshold": self.threshold, "model_id": self.model_id})
