checkpoint_sha256: 6465ef0066a19169f7f291ca5b283d394fb8d29f794b9548156d45647c2aaf64
translation_cm: 5.077
rotation_deg: 0.6923
measured:
  sets:
  - kitti_object
  - nuscenes
  - tri_dgp
  frames: 12
  null_runs: 16
  command: python benchmarks/monitor_limit.py --checkpoint robustcalib/weights/crossmodal.pt --out benchmarks/results --write
  results: benchmarks/results/monitor_limit_crossmodal.md
