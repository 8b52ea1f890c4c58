"""Calibration methods beyond PoseNet's single shot.

* :mod:`robustcalib.methods.classical`: training-free NID (intensity vs grey value) maximisation,
  :func:`~robustcalib.methods.classical.calibrate_classical`.
* :mod:`robustcalib.methods.refine`: test-time refinement of a PoseNet answer with the trained
  IntensityNet / DepthNet consistency losses, :func:`~robustcalib.methods.refine.refine_with_consistency`.

See ``docs/methods.md``.
"""
