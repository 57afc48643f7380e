# The paper's recipe (its section 4.3 and PSMNet's): pretraining on DrivingStereo, finetuning on
# KITTI 2015, the LR loss in both phases, vehicle masks from torchvision's COCO Mask R-CNN
# (R50-FPN), two GPUs.
#
#   python scripts/exp.py paper                                 # = dvc exp run with these params
#   python scripts/exp.py paper -S data.finetune.root=/my/kitti/training -S runtime.nproc_per_node=4
#
# Needs: DrivingStereo and KITTI 2015 at the roots below (or -S others), the COCO weights file
# maskrcnn_resnet50_fpn_coco-bf2d0c1e.pth in $TORCH_HOME/hub/checkpoints/ (nothing is
# downloaded), and GPUs (README, "The paper's recipe").
data:
  pretrain:
    kind: drivingstereo
    root: /data/DrivingStereo
    train_split: null
    options: {resolution: half}
  finetune:
    kind: kitti2015
    root: /data/kitti2015/training
    train_split: data/splits/kitti2015_train.txt
    val_split: data/splits/kitti2015_val.txt
    options: {}
detector:
  weights: coco
  arch: resnet50_fpn
model:
  maxdisp: 192
  width: 32
  num_hourglasses: 3
  variant: stackhourglass
loss:
  variant: disp+fgbg
  lambda: 0.6
  beta: 1.0
pretrain:
  loss: {variant: disp+fgbg, lambda: 0.6, beta: 1.0}
  epochs: 10
  lr: 0.001
  milestones: []
  batch_size: 12
  crop: [256, 512]
finetune:
  epochs: 300
  lr: 0.001
  milestones: [200]
  batch_size: 12
  crop: [256, 512]
runtime:
  nproc_per_node: 2
  # GPUs: CUDA's fp16 autocast; the portable mode pins only CPU kernel libraries, to fp32
  portable: false
