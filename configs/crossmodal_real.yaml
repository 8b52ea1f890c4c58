# Stage 3 of the cross-modal candidate (issue 10): crossmodal.pt (CorrelationPoseNet, stages 1-2 on the
# randomized-rig simulator) fine-tuned on a mix of those simulated frames and the 39 real kitti_raw frames as
# homography rigs.
#   .venv/bin/python benchmarks/train_crossmodal.py --variants correlation_real --minutes 60
# Why: the simulated-only model aligns simulated images (held-out rotation 0.479 -> 0.284 deg) but is worse than
# its start on most real sets -- the sim-to-real appearance gap. Real frames with exact labels fix that only if
# they carry no rig prior, so every copy of a real frame is seen by a freshly rotated camera (+-5 deg about each
# axis: image warped by K R K^-1, T_gt' = R T_gt; robustcalib/data/augment.py), and the simulated part (a new rig
# per street) stays in the mix so the camera height of the one KITTI rig cannot become the answer (a rotation
# does not move the camera: benchmarks/results/shortcut_kitti_raw_homography5.md).
# Sets: kitti_raw is TRAINING data here (all 39 frames of its one drive); the other real sets in ../shared/data
# (kitti_object shares kitti_raw's extrinsic, but not its scene) and simulator seeds >= 31337 are the held-out
# judges; checkpoint choice on the simulated seed-2 validation frames only. The path is relative to the
# repository root (the project's checkout beside ../shared).
seed: 0
data:
  source: mix
  train:
    parts:
      - source: simulator
        seed: 100
        n_frames: 1280
        rig: random
        render_scale: 0.3
        frames_per_scene: 2
        shadows: true
        cache: true
        cache_dir: ~/.cache/robustcalib/simframes
      - source: rig
        path: kitti-raw:../shared/data/kitti_raw/2011_09_26
        cache: true
        repeat: 12                # 468 of 1748 pairs per epoch (27 %), each copy its own rotation
        homography_deg: 5
  val:
    parts:
      - source: simulator
        seed: 2
        n_frames: 32
        rig: random
        render_scale: 0.3
        frames_per_scene: 2
        cache: true
        cache_dir: ~/.cache/robustcalib/simframes
  image_size: [64, 192]
  max_points: 2000
  max_translation: 0.10          # the evaluation range, as stage 2
  max_rotation_deg: 1.0
  intensity_threshold: 0.12     # robustcalib.sim.materials.INTENSITY_THRESHOLD
  num_workers: 0
model:
  coord_scale: 10.0
  depth_scale: 10.0
  posenet:
    fusion: correlation
    corr_radius: 3
    corr_channels: 32
    backbone: resnet10
    encoder_stages: 3
    d_model: 64
    nhead: 4
    num_queries: 8
    num_layers: 2
    dim_feedforward: 128
    dropout: 0.0
  dense:
    backbone: resnet10
    encoder_stages: 3
    decoder_channels: [64, 32, 16, 16]
    input_channels: rgb
loss:
  intensity: 0.0
  depth: 0.0
  pose: 1.0
  match: 1.0
  pred_branch_start: 800
  outside: drop
train:
  iterations: 4000
  init_weights: robustcalib/weights/crossmodal.pt   # the published candidate; train_crossmodal.py's variants
                                                    # start from stage 2's run folder instead (stage 3 as run)
  batch_size: 8
  optimizer: adamw              # SGD (the paper's) left the pose loss flat for 750 steps on this budget
  lr: 0.0002
  momentum: 0.9
  weight_decay: 0.0001
  scheduler: cosine
  warmup_iterations: 50
  grad_clip: 10.0
  threads: 1
  progress: false
  log_every: 20
  image_every: 1000
  val_every: 500
  ckpt_every: 50
