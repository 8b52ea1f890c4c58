# The learned coarse model (issue 26, item c): the cross-modal CorrelationPoseNet (configs/crossmodal_sim.yaml)
# trained for a rough guess, as the first net of a cascade of ranges (RegNet / LCCNet style):
#   python benchmarks/train_coarse.py --max-minutes 20      # resumable, time-boxed; stages r20 then r5
# Differences from crossmodal_sim.yaml, and why:
# * data.max_translation / max_rotation_deg: +-1.5 m / +-20 deg, the range the issue asks the basin to reach
#   (stage r5 of train_coarse.py narrows it to +-0.5 m / +-5 deg, started from r20's best.pt).
# * data.train.route: turn, dt 0.5 s -- drives with turns (robustcalib.sim.scene.turn_route), so the frames see
#   intersections and side streets, as the held-out evaluation drives do (benchmarks/coarse_calibration.py);
#   train seed 2600 and validation seed 3 are not any evaluation seed (held-out: 700+), nor a tuning seed (500-519).
# * image_size 96 x 288: at +-20 deg most of the image's content moves by a quarter of its width; a wider field
#   of the cost volume (corr_radius 4) covers more of that displacement at the coarsest stage.
# * loss.match: 0 -- the correspondence term supervises displacements within the cost volume's radius; at this
#   range most cells' true displacement is outside it (untested: say so in any result).
seed: 0
data:
  source: simulator
  train:
    seed: 2600
    n_frames: 1280
    rig: random
    render_scale: 0.3
    frames_per_scene: 8
    route: turn
    dt: 0.5
    shadows: true
    cache: true
    cache_dir: ~/.cache/robustcalib/simframes_coarse
  val:
    seed: 3
    n_frames: 32
    rig: random
    render_scale: 0.3
    frames_per_scene: 8
    route: turn
    dt: 0.5
    cache: true
    cache_dir: ~/.cache/robustcalib/simframes_coarse
  image_size: [96, 288]
  max_points: 4000
  max_translation: 1.5
  max_rotation_deg: 20.0
  intensity_threshold: 0.12     # robustcalib.sim.materials.INTENSITY_THRESHOLD
  num_workers: 0
model:
  coord_scale: 10.0
  depth_scale: 10.0
  posenet:
    fusion: correlation
    corr_radius: 4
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
  match: 0.0
  pred_branch_start: 800
  outside: drop
train:
  iterations: 6000
  batch_size: 8
  optimizer: adamw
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
  val_every: 250
  ckpt_every: 50
