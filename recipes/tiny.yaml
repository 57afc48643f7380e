# The tiny recipe: the whole pipeline in about a minute of CPU, every stage and path run with
# sizes whose numbers mean nothing (a smoke test; the test suite's pipeline:
# tests/test_pipeline_dvc.py). `python scripts/exp.py tiny`.
synth:
  height: 64
  width: 160
  focal: 160.0
  baseline: 0.5
  workers: 1
  pretrain: {images: 6, seed: 1}
  finetune: {images: 6, seed: 2}
detector: {steps: 2, batch_size: 2}
masks: {batch_size: 2}
model: {maxdisp: 32, width: 8, num_hourglasses: 1}
pretrain: {epochs: 1, batch_size: 2, crop: [32, 96], workers: 0, steps_per_epoch: 2, log_every: 1}
finetune: {epochs: 1, batch_size: 2, crop: [32, 96], workers: 0, steps_per_epoch: 2, log_every: 1}
data:
  finetune: {train_split: data/splits/tiny_train.txt, val_split: data/splits/tiny_val.txt}
eval: {visualisations: 1}
