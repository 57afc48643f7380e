# The benchmark-long profile: the benchmark profile with twice its pretraining and an lr drop,
# so that the L_disp baseline has converged before the ablations finetune from it
# (scripts/ablation.py --profile benchmark-long; docs/RESULTS-benchmark-long.md, "Convergence").
#
# - one shared pretraining with L_disp only, 40 epochs of the 400 pretraining pairs (4000 steps
#   of batch 4), lr 1e-3 then 1e-4 after epoch 30: at constant lr the benchmark profile's
#   pretraining loss was still falling at its end (docs/RESULTS-benchmark.md, "Convergence");
# - finetuning as in the benchmark profile (10 epochs, lr drop after 8), so the two profiles
#   differ in pretraining only and their L_disp runs show what the longer pretraining changed.
pretrain:
  loss: {variant: disp}
  epochs: 40
  milestones: [30]
finetune:
  epochs: 10
  milestones: [8]
