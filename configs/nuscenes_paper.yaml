# RobustCalib on nuScenes (paper Sec. 4.1): all six cameras, official train / val scenes (nuscenes-devkit splits).
# Set the dataroot with:  data.root=/path/to/nuscenes   (needs:  pip install robustcalib[nuscenes])
seed: 0
data:
  source: nuscenes
  root: null
  train:
    version: v1.0-trainval
    split: train
  val:
    version: v1.0-trainval
    split: val
    stride: 10                  # periodic validation on every 10th sample (full val: evaluate)
  cameras: null                 # all six: CAM_FRONT, CAM_FRONT_RIGHT, CAM_BACK_RIGHT, CAM_BACK, CAM_BACK_LEFT, CAM_FRONT_LEFT
  image_size: [256, 448]        # 1600 x 900 resized (16:9 -> 1.75)
  max_points: 12000             # 32-beam LiDAR: fewer points per camera than KITTI
  max_translation: 0.10
  max_rotation_deg: 1.0
  max_depth: 80.0
  intensity_threshold: 0.0392   # 10 / 255 (paper's value for its own 0-255 LiDAR; nuScenes intensities are low)
  val_frames: 3000
  num_workers: 8
model:
  posenet:
    backbone: resnet50
    num_layers: 4
  dense:
    backbone: resnet18
    decoder_channels: [256, 128, 64, 32, 32]
loss:
  intensity: 1.0
  depth: 1.0
  pose: 0.0
train:
  iterations: 240000
  batch_size: 48                # global: 8 GPUs x 6 (one sample per camera of a frame on average)
  lr: 0.01
  momentum: 0.9
  weight_decay: 0.0001
  scheduler: cosine
  warmup_iterations: 500
  grad_clip: 10.0
  amp: true
  log_every: 50
  image_every: 2000
  val_every: 5000
  ckpt_every: 2000
