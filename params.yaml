# Every run of the pipeline is defined by this file. Defaults: the embedded synthetic benchmark,
# sized so `dvc repro` on a fresh clone runs in minutes on a 2-core CPU (345 to 1084 s on the
# CPUs seen here: docs/PERFORMANCE.md). Named sets of overrides are in recipes/.
# The paper's recipe on real data and GPUs: recipes/paper.yaml (README).

# Which data each training phase reads. Each entry is a dataset the masks stage caches
# masks for (masks@pretrain, masks@finetune). kind: kitti2015 | kitti2012 | drivingstereo | sceneflow | rig.
data:
  pretrain:
    kind: kitti2015            # the synthetic benchmark is written in KITTI 2015's layout
    root: data/synth/pretrain
    train_split: null          # null: every image of the root
    options: {}                # reader options, e.g. {resolution: half} for drivingstereo
  finetune:
    kind: kitti2015
    root: data/synth/kitti
    train_split: data/splits/kitti2015_train.txt
    val_split: data/splits/kitti2015_val.txt
    options: {}

# The embedded benchmark (stage synth), written in KITTI 2015's layout: a large set to pretrain
# on (as the paper pretrains on DrivingStereo) and a KITTI-like set of 200 pairs split 160/40.
# f * B = 389 px*m as KITTI's: 80 m is 4.9 px of disparity. Sets differ by seed.
synth:
  height: 128
  width: 416
  focal: 360.0
  baseline: 1.08
  camera_height: 1.65
  workers: 2                   # render processes; output bytes do not depend on it
  # sparse: true gives a set LiDAR-like scan lines instead of dense ground truth
  pretrain: {images: 400, seed: 1, sparse: false}
  finetune: {images: 200, seed: 2, sparse: false}

# The Mask R-CNN whose masks split the depth loss into fg/bg (stage detector).
detector:
  weights: train               # train (from scratch on the synthetic annotations) | coco | path/to/weights.pth
  arch: resnet18_fpn_light     # resnet18_fpn_light | resnet50_fpn | resnet50_fpn_v2
  steps: 300                   # training steps of batch_size images (weights: train only)
  batch_size: 4
  optimizer: adam              # AdamW; sgd also works (lr 0.02)
  lr: 0.001
  seed: 0

# Running the detector over every left image (stages masks@<dataset>).
masks:
  classes: [car, truck, van, bus, bicycle, motorcycle]
  score_threshold: 0.2         # held-out IoU of the detector trained here is flat over 0.1-0.5
  mask_threshold: 0.5
  batch_size: 8

model:
  maxdisp: 128                 # paper: 192
  width: 8                     # feature channels; 32 is the original PSMNet (paper: 32)
  num_hourglasses: 1           # 3 is the original stacked hourglass (paper: 3)
  variant: stackhourglass      # stackhourglass | basic
  align_corners: false         # true: how the original PSMNet checkpoints were trained (README)
  negate_cost: false           # false: softmax over the cost as the released code; true: softmax(-cost) as the paper writes

# The loss of finetuning, the one the paper's tables vary:
# L = L_disp + beta * (lambda * L_fg + (1 - lambda) * L_bg)
# Pretraining has its own (pretrain.loss), so `-S loss.lambda=...` reruns finetune and evaluate.
loss:
  variant: disp+fgbg           # disp | depth | disp+depth | disp+fgbg
  lambda: 0.6
  beta: 1.0
  depth_min: 1.0               # m; pixels of true depth outside [min, max] are left out of L_depth
  depth_max: 80.0
  output_weights: [0.5, 0.7, 1.0]

pretrain:
  # the loss of pretraining; keys left out take the defaults of pipeline.losses.LossConfig
  # (the paper's: beta 1, depth 1-80 m, output weights 0.5/0.7/1.0). The paper pretrains with
  # its loss; the benchmark profile pretrains once with {variant: disp} for all its ablations.
  loss: {variant: disp+fgbg, lambda: 0.6}
  init_weights: null           # null: from scratch; or a checkpoint, ours or the original PSMNet's .tar
  # the fg/bg split's vehicle masks: detector (the masks stage's cache) | oracle (the dataset's
  # own annotation, obj_map) | background-matched (random non-vehicle pixels at the cached
  # mask's depths, image by image) | background-matched-pooled (the same, matched over the
  # set) | depth-matched-any (random pixels of any kind at those depths: mostly the vehicles)
  # | shuffled (another image's cached mask); the last four are the study's controls
  masks: detector
  epochs: 3                    # 0 with init_weights: no pretraining, finetune from those weights
  lr: 0.001
  milestones: []
  batch_size: 4
  crop: [64, 256]              # paper: [256, 512]
  seed: 0
  workers: 2
  steps_per_epoch: null        # null: the whole dataset each epoch
  log_every: 10                # steps between DVCLive rows

finetune:
  masks: detector              # as pretrain.masks
  epochs: 8
  lr: 0.001
  milestones: [6]
  batch_size: 4
  crop: [64, 256]              # paper: [256, 512]
  seed: 0
  workers: 2
  steps_per_epoch: null        # null: the whole dataset each epoch
  log_every: 10                # steps between DVCLive rows

eval:
  depth_edges: [0, 10, 20, 30, 40, 50, 60, 70, 80]
  occluded: true               # true: disp_occ_0 (all pixels); false: disp_noc_0
  visualisations: 3

runtime:
  device: auto                 # auto | cpu | cuda
  # auto | fp32 | bf16 | fp16: autocast's mixed precision for training, evaluation, prediction
  # and the detector. auto: fp16 on CUDA, bf16 on a CPU with bf16 in hardware (avx512_bf16 or
  # AMX), fp32 on other CPUs; a training uses bf16 on the CPU only where this CPU's kernels
  # pass a check of its convolutions (docs/REPRODUCIBILITY.md); the training metrics record
  # which ran (docs/PRECISION.md: why bf16). With portable: true below, fp32
  precision: auto
  # true: every kernel library that picks its code by CPU (oneDNN, MKL, ATen, numpy) pinned to
  # one path all x86 kinds run, and fp32 (precision auto means fp32 then): the same params give
  # the same bits on every kind checked (docs/REPRODUCIBILITY.md), at 2 threads unless
  # OMP_NUM_THREADS says otherwise; slower (bench/README.md, section 12). false: this CPU's
  # fastest kernels and `precision` as set, auto being the fast, machine-specific choice
  portable: true
  # true: training recomputes the feature extraction's and the 3D aggregation's activations in
  # backward instead of keeping them: the same weights, about 0.55x the memory for about 1.3x
  # the time (bench/README.md, section 1)
  activation_checkpointing: false
  # true: glibc keeps freed memory in the process instead of handing big tensors' pages back
  # to the kernel and faulting them in again every step (pipeline/host_memory.py): no value
  # changes; bench/README.md, section 7
  keep_freed_memory: true
  # training processes per machine: 1 trains in the stage's own process; N > 1 makes the
  # training stages launch torch's torchrun themselves (DDP, one process per GPU, gloo on the
  # CPU; batch_size stays the global batch). nnodes > 1: every machine runs the same stage and
  # they meet at rendezvous (host:port of one of them: torchrun's --rdzv_endpoint)
  nproc_per_node: 1
  nnodes: 1
  rendezvous: localhost:29400
