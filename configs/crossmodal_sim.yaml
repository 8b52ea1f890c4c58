# The cross-modal default candidate (issue 10): CorrelationPoseNet on the randomized-rig simulator.
#   .venv/bin/python benchmarks/train_crossmodal.py --minutes 60     # resumable, time-boxed
# Differences from default_sim.yaml, and why:
# * data: rig "random" -- a new rig per street (heading, tilt, roll, offsets, LiDAR height/tilt/beams, FoV,
#   aspect, distortion; robustcalib.sim.rigs.RANDOM_RIG_RANGES), so the truth varies far more than the
#   +-10 cm / +-1 deg decalibration and the LiDAR channels alone cannot tell it (benchmarks/shortcut_check.py).
#   Frames are rendered on the fly in the first epoch and kept in memory (cache: true).
# * model.posenet.fusion: correlation -- image and LiDAR encoders compared through a cost volume, so image
#   information can reach the heads only as agreement between the two sensors.
# * loss.match: 1 -- the cost volume is supervised with the true displacement of every cell's LiDAR points
#   (robustcalib/losses/correspondence.py): without it neither variant learned anything in 1400 steps (pose
#   loss flat at 0.5); with it the held-out rx error fell by half within 900 steps (issue 10 notes).
# * loss.pose: 1 and no dense nets (intensity = depth = 0): on simulated data the label is exact, and on the
#   2-core CPU IntensityNet + DepthNet take about two thirds of a step; the paper's consistency terms stay
#   for label-free fine-tuning on real frames (configs/kitti_paper.yaml and train_crossmodal --finetune).
# Seeds: train 100, validation (checkpoint choice) 2; evaluation uses seeds >= 31337, never seen here.
seed: 0
data:
  source: simulator
  train:
    seed: 100
    n_frames: 1280
    rig: random
    render_scale: 0.3
    frames_per_scene: 2
    shadows: true
    cache: true
    cache_dir: ~/.cache/robustcalib/simframes
  val:
    seed: 2
    n_frames: 32
    rig: random
    render_scale: 0.3
    frames_per_scene: 2
    cache: true
    cache_dir: ~/.cache/robustcalib/simframes
  image_size: [64, 192]
  max_points: 2000
  max_translation: 0.20          # twice the evaluation range (+-10 cm / +-1 deg): at 64 x 192 a 1 deg error is
  max_rotation_deg: 2.0         # ~2 px, and with SGD on the +-1 deg range neither variant learned in 750 steps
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
  iterations: 9000
  batch_size: 8
  optimizer: adamw              # SGD (the paper's) left the pose loss flat for 750 steps on this budget
  lr: 0.0005
  momentum: 0.9
  weight_decay: 0.0001
  scheduler: cosine
  warmup_iterations: 100
  grad_clip: 10.0
  threads: 1
  progress: false
  log_every: 20
  image_every: 1000
  val_every: 500
  ckpt_every: 50
