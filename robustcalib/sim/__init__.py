"""robustcalib.sim: a synthetic street world seen by a camera rig and a spinning multi-beam LiDAR.

``scene`` (streets from a seed), ``materials`` (image albedo + LiDAR reflectivity), ``raycast`` (Embree),
``camera`` (pinhole/distorted rays, shading, noise), ``lidar`` (HDL-64/32-like sweeps), ``rigs`` (KITTI-like,
nuScenes-like, rig.yaml) and ``source`` (:class:`~robustcalib.sim.source.SimulatedSource`, a FrameSource).
See ``docs/simulator.md``.
"""
