# The shipped default model (robustcalib/weights/default.pt): a CPU-sized RobustCalib trained on the simulator.
#   .venv/bin/python benchmarks/train_default.py      # simulates the data once, then trains (resumable)
# Same code as the paper configs, only smaller: ResNet-10 encoders (torchvision BasicBlocks, one per stage)
# cut after stage 3 (stride 16: a 4 x 12 feature map at 64 x 192), a small transformer, 64 x 192 input;
# 4.5 M weights in all (18 MB), so that the checkpoint can ship in the repository. The frames are simulated
# once to disk (benchmarks/train_default.py) at 373 x 112 and resized to the input size.
seed: 0
data:
  source: rig
  train:
    path: runs/data/sim_train/rig.yaml   # robustcalib simulate --seed 0 --frames 480 --render-scale 0.3 --frames-per-scene 4
    cache: true
  val:
    path: runs/data/sim_val/rig.yaml     # robustcalib simulate --seed 1 --frames 32 --render-scale 0.3 --frames-per-scene 4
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
  pose: 0.0
  pred_branch_start: 800
  outside: border               # what the shipped runs used (the default is drop: see docs/training.md)
train:
  iterations: 4000
  batch_size: 4
  lr: 0.01
  momentum: 0.9
  weight_decay: 0.0001
  scheduler: cosine
  warmup_iterations: 100
  grad_clip: 10.0
  threads: 1                    # torch intra-op threads: 2 collapse when another process holds a core
  net_threads: 3                # PoseNet, IntensityNet, DepthNet side by side (same bits; docs/training.md)
  progress: false
  log_every: 20
  image_every: 500
  val_every: 250
  ckpt_every: 50
