"""Named numbers shared by the library, its configs' defaults and the CLI (one name per number; no imports
of the rest of robustcalib, so any layer may use it).

The Euler convention has its own home, :data:`robustcalib.geometry.transforms.EULER_CONVENTION`, and the
simulator's intensity threshold :data:`robustcalib.sim.materials.INTENSITY_THRESHOLD`.
"""

import math

#: one degree in radians: the unit of PoseNet's rotation head and of the direct pose term
ONE_DEGREE = math.radians(1.0)
#: the paper's binary intensity label threshold: 30 on KITTI's 0-255 reflectance scale, on the [0, 1] scale
KITTI_INTENSITY_THRESHOLD = 30 / 255
#: the paper's decalibration range, per axis: +-10 cm and +-1 deg
MAX_TRANSLATION_M = 0.10
MAX_ROTATION_DEG = 1.0
