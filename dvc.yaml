# The LR-PSMNet pipeline. Each stage depends on every project module its script imports (its
# import closure: tests/test_dvc_deps.py checks it) and on exactly the params it reads.
stages:
  synth:
    # one stage per set; a set no stage of the run reads is not rendered (stages/synth.py)
    foreach:
      pretrain: data/synth/pretrain
      finetune: data/synth/kitti
    do:
      cmd: python stages/synth.py ${key}
      deps:
        - stages/synth.py
        - stages/stage_params.py
        - stages/portable_start.py
        - pipeline/__init__.py
        - pipeline/classes.py
        - pipeline/config_dicts.py
        - pipeline/errors.py
        - pipeline/geometry.py
        - pipeline/host_memory.py
        - pipeline/io.py
        - pipeline/machine.py
        - pipeline/output_files.py
        - pipeline/portable.py
        - pipeline/runtime.py
        - pipeline/datasets
      params:
        - synth
        - data.${key}.root
        # the detector trains on the pretraining set's annotations (stages/synth.py: used)
        - detector.weights
        - runtime.portable
      outs:
        - ${item}

  detector:
    cmd: python stages/detector.py
    deps:
      - stages/detector.py
      - stages/stage_params.py
      - stages/portable_start.py
      - pipeline/__init__.py
      - pipeline/checkpoint_files.py
      - pipeline/classes.py
      - pipeline/config_dicts.py
      - pipeline/errors.py
      - pipeline/fingerprint.py
      - pipeline/geometry.py
      - pipeline/host_memory.py
      - pipeline/io.py
      - pipeline/machine.py
      - pipeline/output_files.py
      - pipeline/portable.py
      - pipeline/precision_check.py
      - pipeline/runtime.py
      - pipeline/datasets
      - pipeline/masks
      # the synthetic pretraining set's instance annotations, where it trains (weights: train);
      # with coco or a checkpoint the folder holds only a note
      - data/synth/pretrain
    params:
      - detector
      - runtime.device
      - runtime.precision
      - runtime.portable
      - runtime.keep_freed_memory
    outs:
      - models/detector/model.pt
    metrics:
      - results/detector/metrics.json:
          cache: false

  masks:
    foreach: ${data}
    do:
      cmd: python stages/masks.py ${key}
      deps:
        - stages/masks.py
        - stages/stage_params.py
        - stages/portable_start.py
        - pipeline/__init__.py
        - pipeline/checkpoint_files.py
        - pipeline/classes.py
        - pipeline/config_dicts.py
        - pipeline/errors.py
        - pipeline/fingerprint.py
        - pipeline/geometry.py
        - pipeline/host_memory.py
        - pipeline/io.py
        - pipeline/machine.py
        - pipeline/output_files.py
        - pipeline/portable.py
        - pipeline/runtime.py
        - pipeline/datasets
        - pipeline/masks
        - models/detector/model.pt
        - ${item.root}
      params:
        # every image of the set is masked: its split does not matter here
        - data.${key}.kind
        - data.${key}.root
        - data.${key}.options
        - masks
        - runtime.device
        - runtime.precision
        - runtime.portable
        - runtime.keep_freed_memory
      outs:
        - data/masks/${key}.h5
      metrics:
        - results/masks/${key}/metrics.json:
            cache: false

  stats:
    cmd: python stages/stats.py
    deps:
      - stages/stats.py
      - stages/stage_params.py
      - stages/portable_start.py
      - pipeline/__init__.py
      - pipeline/config_dicts.py
      - pipeline/errors.py
      - pipeline/geometry.py
      - pipeline/host_memory.py
      - pipeline/io.py
      - pipeline/machine.py
      - pipeline/output_files.py
      - pipeline/portable.py
      - pipeline/runtime.py
      - pipeline/pixel_statistics.py
      - pipeline/datasets
      - ${data.pretrain.root}
      - ${data.finetune.root}
    params:
      - data
      - runtime.portable
    metrics:
      - results/stats/metrics.json:
          cache: false

  pretrain:
    cmd: python stages/train.py pretrain
    deps:
      - stages/train.py
      - stages/dvclive_logger.py
      - stages/stage_params.py
      - stages/portable_start.py
      - pipeline/__init__.py
      - pipeline/checkpoint_files.py
      - pipeline/config_dicts.py
      - pipeline/errors.py
      - pipeline/fingerprint.py
      - pipeline/geometry.py
      - pipeline/host_memory.py
      - pipeline/io.py
      - pipeline/losses.py
      - pipeline/machine.py
      - pipeline/output_files.py
      - pipeline/portable.py
      - pipeline/precision_check.py
      - pipeline/runtime.py
      - pipeline/datasets
      - pipeline/engine
      - pipeline/masks
      - pipeline/models
      - data/splits
      - ${data.pretrain.root}
      - data/masks/pretrain.h5
    params:
      - data.pretrain
      - model
      - pretrain
      - runtime
      # the mask cache must have been made with these (training checks its attributes)
      - masks.classes
      - masks.score_threshold
      - masks.mask_threshold
    # no persistent outputs: the checkpoint lives in models/pretrain/ outside DVC, so that the
    # run cache restores a finished pretraining (stages/train.py)
    outs:
      - models/pretrain/model.pt
      # cached, not in Git: a stage with an uncached output that is no metric or plot gets no
      # run-cache entry
      - results/pretrain/live
    metrics:
      - results/pretrain/metrics.json:
          cache: false

  finetune:
    cmd: python stages/train.py finetune
    deps:
      - stages/train.py
      - stages/dvclive_logger.py
      - stages/stage_params.py
      - stages/portable_start.py
      - pipeline/__init__.py
      - pipeline/checkpoint_files.py
      - pipeline/config_dicts.py
      - pipeline/errors.py
      - pipeline/fingerprint.py
      - pipeline/geometry.py
      - pipeline/host_memory.py
      - pipeline/io.py
      - pipeline/losses.py
      - pipeline/machine.py
      - pipeline/output_files.py
      - pipeline/portable.py
      - pipeline/precision_check.py
      - pipeline/runtime.py
      - pipeline/datasets
      - pipeline/engine
      - pipeline/masks
      - pipeline/models
      - data/splits
      - ${data.finetune.root}
      - data/masks/finetune.h5
      - models/pretrain/model.pt
    params:
      - data.finetune
      - model
      - loss
      - finetune
      - runtime
      - masks.classes
      - masks.score_threshold
      - masks.mask_threshold
    outs:
      - models/finetune/model.pt
      # cached, not in Git: a stage with an uncached output that is no metric or plot gets no
      # run-cache entry
      - results/finetune/live
    metrics:
      - results/finetune/metrics.json:
          cache: false

  evaluate:
    cmd: python stages/evaluate.py
    deps:
      - stages/evaluate.py
      - stages/stage_params.py
      - stages/portable_start.py
      - pipeline/__init__.py
      - pipeline/checkpoint_files.py
      - pipeline/config_dicts.py
      - pipeline/errors.py
      - pipeline/prediction_scoring.py
      - pipeline/fingerprint.py
      - pipeline/geometry.py
      - pipeline/host_memory.py
      - pipeline/io.py
      - pipeline/metrics.py
      - pipeline/machine.py
      - pipeline/output_files.py
      - pipeline/portable.py
      - pipeline/runtime.py
      - pipeline/viz.py
      - pipeline/datasets
      - pipeline/engine
      - pipeline/masks/__init__.py
      - pipeline/masks/store.py
      - pipeline/models
      - data/splits
      - ${data.finetune.root}
      # fg/bg of validation samples without their own annotation (no obj_map)
      - data/masks/finetune.h5
      - models/pretrain/model.pt
      - models/finetune/model.pt
    params:
      - data.finetune
      - eval
      - runtime.device
      - runtime.precision
      - runtime.portable
      - runtime.keep_freed_memory
    outs:
      - results/evaluate/disp_0
      - results/evaluate/pretrained/disp_0
      - results/evaluate/images:
          cache: false
      - results/evaluate/pretrained/images:
          cache: false
      # drawn by the top-level plot "Depth EPE per bin (m)" (declared once, there)
      - results/evaluate/depth_bins.json:
          cache: false
    metrics:
      - results/evaluate/metrics.json:
          cache: false
      - results/evaluate/pretrained/metrics.json:
          cache: false

plots:
  - Training loss (pretrain):
      x: step
      y:
        results/pretrain/live/plots/metrics/train/loss.tsv: loss
  - Training loss (finetune):
      x: step
      y:
        results/finetune/live/plots/metrics/train/loss.tsv: loss
  - Depth EPE per bin (m):
      # the bins are labels ("0-10"): an ordinal x axis (linear would read them as numbers)
      template: scripts/plots_depth_bins.json
      x_label: depth bin (m)
      y_label: depth EPE (m)
      x: bin
      y:
        results/evaluate/depth_bins.json: [all, fg, bg]
  - results/evaluate/images
