# The LR-PSMNet pipeline. Each stage reads exactly the params sections it lists.
stages:
  synth:
    cmd: python stages/synth.py
    deps:
      - stages/synth.py
      - pipeline/datasets/synthetic.py
    params:
      - synth
    outs:
      - data/synth/pretrain
      - data/synth/kitti

  detector:
    cmd: python stages/detector.py
    deps:
      - stages/detector.py
      - pipeline/masks
      - ${data.pretrain.root}
    params:
      - data
      - detector
      - runtime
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
        - pipeline/masks
        - models/detector/model.pt
        - ${item.root}
      params:
        - data
        - masks
        - runtime
      outs:
        - data/masks/${key}.h5
      metrics:
        - results/masks/${key}/metrics.json:
            cache: false

  stats:
    cmd: python stages/stats.py
    deps:
      - stages/stats.py
      - pipeline/stats.py
      - ${data.pretrain.root}
      - ${data.finetune.root}
    params:
      - data
    metrics:
      - results/stats/metrics.json:
          cache: false

  pretrain:
    cmd: python stages/train.py pretrain
    deps:
      - stages/train.py
      - pipeline/engine
      - pipeline/models
      - pipeline/losses.py
      - pipeline/datasets
      - ${data.pretrain.root}
      - data/masks/pretrain.h5
    params:
      - data
      - model
      - pretrain
      - runtime
    outs:
      - models/pretrain/model.pt
      - models/pretrain/checkpoint.pt:
          persist: true
      - results/pretrain/live:
          cache: false
          persist: true
    metrics:
      - results/pretrain/metrics.json:
          cache: false

  finetune:
    cmd: python stages/train.py finetune
    deps:
      - stages/train.py
      - pipeline/engine
      - pipeline/models
      - pipeline/losses.py
      - pipeline/datasets
      - ${data.finetune.root}
      - data/masks/finetune.h5
      - models/pretrain/model.pt
    params:
      - data
      - model
      - loss
      - finetune
      - runtime
    outs:
      - models/finetune/model.pt
      - models/finetune/checkpoint.pt:
          persist: true
      - results/finetune/live:
          cache: false
          persist: true
    metrics:
      - results/finetune/metrics.json:
          cache: false

  evaluate:
    cmd: python stages/evaluate.py
    deps:
      - stages/evaluate.py
      - pipeline/engine
      - pipeline/metrics.py
      - pipeline/evaluation.py
      - ${data.finetune.root}
      - models/pretrain/model.pt
      - models/finetune/model.pt
    params:
      - data
      - eval
      - runtime
    outs:
      - results/evaluate/disp_0
      - results/evaluate/pretrained/disp_0
      - results/evaluate/images:
          cache: false
      - results/evaluate/pretrained/images:
          cache: false
    metrics:
      - results/evaluate/metrics.json:
          cache: false
      - results/evaluate/pretrained/metrics.json:
          cache: false
    plots:
      - results/evaluate/depth_bins.json:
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
      template: linear
      x: bin
      y:
        results/evaluate/depth_bins.json: [all, fg, bg]
  - results/evaluate/images
