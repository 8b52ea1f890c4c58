# CPU-sized RobustCalib on the simulator: learns visibly within minutes on a laptop CPU.
#   robustcalib train configs/synthetic_small.yaml --out runs/synthetic_small
# Same code as the paper configs, only smaller: ResNet-10 encoders cut after stage 3, a small transformer,
# 64 x 192 input, frames rendered in memory. Unlike the paper it adds the direct pose term (loss.pose = 1):
# on this budget pure consistency learning drifts along the vertical translation / roll valley instead of
# converging (measured in docs/RESULTS.md, ablations; docs/training.md says why); loss.pose=0 is the paper.
seed: 0
data:
  source: simulator
  train:
    seed: 0
    n_frames: 48
    rig: kitti
    render_scale: 0.16          # 1242 x 375 KITTI-like camera rendered at ~199 x 60
    frames_per_scene: 6         # 8 streets
    cache: true                 # render each frame once per process
  val:
    seed: 1
    n_frames: 12
    rig: kitti
    render_scale: 0.16
    frames_per_scene: 6
    cache: true
  image_size: [64, 192]
  max_points: 2000
  max_translation: 0.10
  max_rotation_deg: 1.0
  intensity_threshold: 0.12     # robustcalib.sim.materials.INTENSITY_THRESHOLD
  num_workers: 0
model:
  coord_scale: 10.0
  depth_scale: 10.0
  posenet:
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
  intensity: 1.0
  depth: 0.2
  pose: 1.0
  pred_branch_start: 150
train:
  iterations: 400
  batch_size: 4
  lr: 0.01
  momentum: 0.9
  weight_decay: 0.0001
  scheduler: cosine
  grad_clip: 10.0
  threads: 1
  log_every: 10
  image_every: 100
  val_every: 100
  ckpt_every: 100
