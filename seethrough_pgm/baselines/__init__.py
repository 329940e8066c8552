"""Baselines and the method registry the evaluation uses.

Every method has ``predict(image, camera) -> SceneMockup`` (``SeeThrough.predict``'s
signature). :func:`make_method` builds one by name:

- ``seethrough``: the full pipeline (``seethrough_pgm.pipeline.SeeThrough``);
- ``no-pairwise``: the paper's ablation without the scene prior (``pairwise=False``);
- ``single-iteration``: the paper's ablation with one round of selection (``iterations=1``);
- ``detector``: direct detection (CenterNet on our renders), lifted to 3D with the camera and the
  template (:mod:`seethrough_pgm.baselines.detector`);
- ``exemplar``: Aubry et al. 2014 style HOG exemplar-LDA matching, lifted by a box fit
  (:mod:`seethrough_pgm.baselines.exemplar`).

Torch and the shipped artefacts are loaded only when a method is made. See
``docs/baselines.md``.
"""

from __future__ import annotations

import importlib
from typing import Any

from seethrough_pgm.inference.config import InferenceConfig
from seethrough_pgm.pipeline import SeeThrough

__all__ = ["METHODS", "make_method"]

#: The method names :func:`make_method` knows, in the evaluation's order.
METHODS: tuple[str, ...] = ("seethrough", "no-pairwise", "single-iteration", "detector", "exemplar")
#: Where the baselines' classes live (imported when a method is made: they load torch).
_BASELINES = {"detector": "seethrough_pgm.baselines.detector:CenterNetDetector",
              "exemplar": "seethrough_pgm.baselines.exemplar:ExemplarDetector"}


def make_method(name: str, *, config: Any = None, **kwargs: Any) -> Any:
    """A method object with ``predict(image, camera) -> SceneMockup``.

    Parameters
    ----------
    name : str
        One of :data:`METHODS`.
    config : InferenceConfig, optional
        For the three SeeThrough variants: the base config (the ablations change one field).
    **kwargs
        Passed to the constructor (``SeeThrough``, ``CenterNetDetector.load_default`` or
        ``ExemplarDetector.load_default``), e.g. ``solver=``, ``threshold=``.

    Raises
    ------
    ValueError
        For an unknown name (the message lists the known ones).
    """
    if name not in METHODS:
        raise ValueError(f"unknown method {name!r}; known: {', '.join(METHODS)}")
    if name in ("seethrough", "no-pairwise", "single-iteration"):
        cfg = config or InferenceConfig.load_default()
        if name == "no-pairwise":
            cfg = cfg.replace(pairwise=False)
        elif name == "single-iteration":
            cfg = cfg.replace(iterations=1)
        st = SeeThrough(config=cfg, **kwargs)
        st.name = name
        return st
    if config is not None:
        raise ValueError(f"method {name!r} takes no InferenceConfig")
    module, cls = _BASELINES[name].split(":")
    return getattr(importlib.import_module(module), cls).load_default(**kwargs)
