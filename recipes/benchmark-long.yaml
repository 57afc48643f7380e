# The benchmark-long recipe: the paper's ablations (docs/RESULTS-benchmark-long.md;
# `python scripts/studies.py run --recipe benchmark-long`).
#
# - one shared pretraining with L_disp only, 40 epochs of the 400 pretraining pairs (4000 steps
#   of batch 4), lr 1e-3 then 1e-4 after epoch 30: long enough that the L_disp baseline has
#   converged before the ablations finetune from it (the report's "Convergence");
# - finetuning 10 epochs of the 160 training pairs, lr drop after epoch 8 (the paper's 2/3 rule).
pretrain:
  loss: {variant: disp}
  epochs: 40
  milestones: [30]
finetune:
  epochs: 10
  milestones: [8]
