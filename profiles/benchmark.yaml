# The benchmark profile: params.yaml overrides for the ablation study of docs/RESULTS-benchmark.md
# (scripts/ablation.py --profile benchmark). Larger than the quick default in training length:
#
# - one shared pretraining with L_disp only, 20 epochs of the 400 pretraining pairs (2000 steps
#   of batch 4), against the default's 3 epochs; every ablation finetunes from it, so a pair of
#   experiments differs in the finetuning loss only (and seeds vary finetuning's crops and order);
# - finetuning 10 epochs of the 160 training pairs (400 steps), lr 1e-3 then 1e-4 after epoch 8
#   (the paper's 2/3 rule, as in its 300-epoch schedule).
#
# Everything else (data, model, crop, evaluation) is params.yaml's. What a run costs on the
# 2-core CPU: see docs/RESULTS-benchmark.md ("Cost").
pretrain:
  loss: {variant: disp}
  epochs: 20
finetune:
  epochs: 10
  milestones: [8]
