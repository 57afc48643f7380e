"""Training and inference engine: the loops that use the models, losses and data.

- training_config: ModelConfig, TrainConfig, build_model
- mask_sources: where the fg/bg split's masks come from (detector, oracle, and the study's
  random controls)
- trainer: train() with per-epoch checkpoints, exact resume, NaN stop, AMP, DDP; progress
  through the caller's TrainingLogger; returns a TrainingResult
- training_loader: the batches of a run (each process's share, the seeded loader, per-epoch
  seeding)
- training_checkpoint: checkpoint/model file formats and the settings fingerprint
- distributed: the DDP model, batch share and replica checks (processes: pipeline.runtime)
- model_evaluation: evaluate_model(), one model over a reader's images
- model_loading: load_model(), a checkpoint's model rebuilt with its settings (checked)
- stereo_prediction: one stereo pair or many -> disparity, depth, point cloud
  (prediction_inputs finds and reads the pairs, prediction_outputs writes the files)

Nothing is imported here, so that importing one module (e.g. the configs) does not load the
others: a script's import closure (what it must declare it depends on) stays its own.
"""
