# The decisive recipe: the study of docs/RESULTS.md's question, semantics or reweighting
# (`python scripts/studies.py run --recipe decisive --parts decisive`; its plan is study/decisive/plan.py).
#
# - every variant pretrains with its own loss (the runs set pretrain.loss, pretrain.masks and
#   pretrain.seed): 40 epochs of the 400 pretraining pairs (4000 steps of batch 4), lr 1e-3 then
#   1e-4 after epoch 30, as the benchmark-long recipe, whose L_disp pretraining had converged;
# - finetuning 10 epochs, lr drop after 8, as the benchmark-long recipe;
# - the model, crops and evaluation are params.yaml's (width 8, one hourglass, maxdisp 128,
#   64 x 256 crops): the paper's network costs about 4x per step here and would not fit the
#   study's 10 CPU hours with its seeds (study/decisive/plan.py: the cost estimate).
pretrain:
  epochs: 40
  milestones: [30]
finetune:
  epochs: 10
  milestones: [8]
