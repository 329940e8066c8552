"""SeeThrough: finding chairs (and other object classes) in heavily occluded indoor images.

The package is built in layers; a module imports only from its own layer or lower ones
(``tests/test_layers.py`` checks it from the import graph). Low to high:

0. base: ``paths`` (shipped data, ``../shared``), ``atomic`` (atomic writes), ``images``
   (reading photos safely);
1. ``world``: ``geometry`` (poses, y up, floor y = 0, metres), ``boxes`` (ground-aligned 3D
   boxes, IoU3D), ``camera`` (pinhole), ``schema`` (scene, camera, annotation and mockup
   documents), ``mockup`` (the pipeline's output), ``visualize`` (its pictures);
2. ``objects``: ``models`` (procedural 3D models with keypoints), ``template`` (PCA),
   ``prior`` (pair GMM), ``ObjectClass`` and the shipped classes; and ``export`` (a mockup
   as one mesh);
3. ``keypoints`` (detector network, training, peaks) and ``synth`` (scenes, renderer,
   datasets), which never import each other;
4. ``candidates`` (proposals, fitting, refinement, the cap);
5. ``inference`` (factor graph of the candidates, rounds of refined selection);
6. ``pipeline`` (``SeeThrough``, composing the stages);
7. ``camera_estimation`` and the scoring of ``evaluation`` (``metrics``, ``measures``);
8. ``baselines``;
9. the rest of ``evaluation`` (studies, reports, tuning);
10. ``cli`` (the ``seethrough`` command).

``factors`` and ``solvers`` sit below all of it. Old module paths (``seethrough_pgm.camera``,
``.schema``, ``.template``, ``.synth.models``, ...) stay importable as aliases of the new ones.
Import the submodules directly.
"""

__version__ = "0.1.0"
__all__ = ["__version__"]
