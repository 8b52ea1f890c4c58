# RobustCalib on KITTI odometry, as in the paper (Sec. 4.1-4.2) and LCCNet's split:
# sequences 01-21 train, 00 test; decalibration +-10 cm / +-1 deg per axis; SGD 0.01 / 0.9 / 1e-4, cosine, 240k its.
# Set the dataset folder (the one holding sequences/) with:  data.root=/path/to/kitti/odometry
# 8 GPUs:  torchrun --nproc_per_node=8 -m robustcalib train configs/kitti_paper.yaml data.root=...
seed: 0
data:
  source: kitti_odometry
  root: null
  train:
    sequences: ["01", "02", "03", "04", "05", "06", "07", "08", "09", "10", "11",
                "12", "13", "14", "15", "16", "17", "18", "19", "20", "21"]
  val:
    sequences: ["00"]
  cameras: ["image_2"]
  image_size: [256, 512]        # LCCNet's network input (H, W); images are resized, K scaled to match
  max_points: 20000             # points in the camera's view (+ margin) kept per sample
  max_translation: 0.10
  max_rotation_deg: 1.0
  max_depth: 80.0
  intensity_threshold: 0.1176   # paper: 30 on KITTI's 0-255 reflectance scale (30 / 255)
  val_frames: 500               # periodic validation on 500 evenly spread test frames (full test: evaluate)
  val_perturbations: null       # e.g. runs/kitti_paper/val_perturbations.csv for a fixed table
  num_workers: 8                # per rank
model:
  coord_scale: 10.0
  depth_scale: 10.0
  posenet:
    backbone: resnet50          # paper
    pretrained: null            # local torchvision ImageNet .pth, if you have one
    d_model: 256
    nhead: 8
    num_queries: 16
    num_layers: 4
    dim_feedforward: 1024
    dropout: 0.1
  dense:
    backbone: resnet18          # paper
    pretrained: null
    decoder_channels: [256, 128, 64, 32, 32]
    input_channels: pseudo_image
loss:
  intensity: 1.0
  depth: 1.0
  pose: 0.0                     # the paper is pure consistency learning
  detach_dense_in_pred_branch: true
  pyramid_levels: 1
train:
  iterations: 240000
  batch_size: 32                # global: 8 GPUs x 4
  lr: 0.01
  momentum: 0.9
  weight_decay: 0.0001
  scheduler: cosine
  warmup_iterations: 500
  grad_clip: 10.0
  amp: true
  max_bad_steps: 10
  log_every: 50
  image_every: 2000
  val_every: 5000
  ckpt_every: 2000
