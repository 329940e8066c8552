"""The world: geometry, cameras, the schema of scenes and mockups, and pictures of them.

Layer 1 of :mod:`seethrough_pgm` (above ``paths``, ``atomic`` and ``images``; below ``objects``):

- :mod:`~seethrough_pgm.world.geometry`: poses in the world frame (y up, floor y = 0, metres);
- :mod:`~seethrough_pgm.world.boxes`: ground-aligned 3D boxes, their intersections and IoU3D;
- :mod:`~seethrough_pgm.world.scene_objects`: a scene's objects as the measures see them (boxes, azimuths, classes);
- :mod:`~seethrough_pgm.world.readers`: typed field readers of the JSON documents;
- :mod:`~seethrough_pgm.world.camera`: the pinhole :class:`~seethrough_pgm.world.camera.Camera`;
- :mod:`~seethrough_pgm.world.schema`: scene, camera, annotation and mockup documents;
- :mod:`~seethrough_pgm.world.mockup`: the pipeline's output, :class:`SceneMockup`;
- :mod:`~seethrough_pgm.world.visualize`: overlay and top-view pictures of a mockup.

Nothing here knows an object class's keypoints or models (that is :mod:`seethrough_pgm.objects`).
The old paths (``seethrough_pgm.camera``, ``.schema``, ``.geometry``, ``.mockup``,
``.visualize``, ``.evaluation.boxes``) are aliases of these modules.
"""
