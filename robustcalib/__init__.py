"""robustcalib: targetless, single-shot LiDAR-camera extrinsic calibration (RobustCalib, CVPR 2024).

Pipeline, one sub-package each: ``data`` (frames from every source, the simulator in ``sim``) ->
``geometry`` (rigid transforms, the one Euler convention, projection, pseudo-image, perturbations) ->
``models`` (PoseNet, IntensityNet, DepthNet) -> ``losses`` (consistency criterion) -> ``engine``
(training, checkpoints) -> ``evaluation`` (metrics, evaluate, calibrate) -> ``cli``.
"""

from robustcalib.errors import RobustCalibError

__version__ = "0.1.0"
__all__ = ["RobustCalibError", "__version__"]
