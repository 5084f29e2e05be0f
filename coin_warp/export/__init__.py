"""Exporting a fit for other tools and for a person to look at (``coin-warp export``).

From a ``result.npz`` (``FitResult``) into one folder, all files or none (docs/export.md):

- ``smpl_world.npz``, ``cameras_world.tum``, ``meshes/*.obj``, ``motion.mp4``/``.png``
  (coin_warp.export.files): for scripts and SLAM tools;
- ``motion.glb`` (coin_warp.export.gltf): an animated, skinned glTF for Blender and other
  DCC tools;
- ``motion.rrd`` (coin_warp.export.recording): a Rerun recording with the posed mesh, the
  skeleton, contacts, cameras, scene points and 2D keypoints on one timeline;
- ``overlay.mp4`` (coin_warp.export.overlay): the fitted body drawn over the observations'
  video by the Warp rasterizer, beside a world view.

``coin-warp report RUN_DIR`` (coin_warp.export.report) makes one HTML page of a fit's folder.

``export_result`` (coin_warp.export.outputs) checks every input before the first file is
written (coin_warp.export.inputs).
"""

from coin_warp.export.outputs import OUTPUTS, export_result

__all__ = ["OUTPUTS", "export_result"]
