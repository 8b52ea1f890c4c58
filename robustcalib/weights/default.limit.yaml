checkpoint_sha256: 490ce59a2e1dd780398b9962aa31fea370457f6d03ef60f1895641c8e5f27b0c
translation_cm: 11.55
rotation_deg: 1.2405
measured:
  sets:
  - kitti_object
  - nuscenes
  - tri_dgp
  frames: 12
  null_runs: 16
  command: python benchmarks/monitor_limit.py --checkpoint robustcalib/weights/default.pt --out benchmarks/results --write
  results: benchmarks/results/monitor_limit_default.md
