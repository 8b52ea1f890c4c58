checkpoint_sha256: 4cbbbf41d78bc591e523e765ffe59b35d45eb6b4311ee325eeda3f338f17eb30
translation_cm: 4.243
rotation_deg: 0.5793
measured:
  sets:
  - kitti_object
  - nuscenes
  - tri_dgp
  frames: 12
  null_runs: 16
  command: python benchmarks/monitor_limit.py --checkpoint robustcalib/weights/crossmodal.pt --out benchmarks/results --write
  results: benchmarks/results/monitor_limit_crossmodal.md
