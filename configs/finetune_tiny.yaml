# Tiny fine-tuning run for a 2-core CPU (tests, make demo): seconds per step on 160x120 clips.
# Same keys as configs/finetune.yaml (documented there); only the sizes differ.

seed: 0              # master seed
steps: 4             # optimiser steps
max_image_width: 128   # shrink clips to at most 128 px wide (640x480 -> 128x96) for CPU speed
accumulation: 1      # clips per step per process
data_roots: []       # --data-root DIR
loops_db: null       # --loops FILE
weights: scratch     # random weights with the structure-only warm-up (--from-scratch); or --weights FILE
out: runs/finetune_tiny   # --out RUN_DIR
force_resume: false  # --force

curriculum_file: curriculum.yaml   # DDPG agent, w0 = 0.1
curriculum: {}       # no overrides

sampling:            # the clip sampler (autoloop.sampling.SamplingConfig; every key documented there)
  num_frames: 10       # frames per clip: 8 initial frames + 2 added during the iterations
  loop_clip_share: 1.0  # share of loop clips; the rest are plain DPVO clips without loop loss
  min_gt_overlap: 0.5   # train only on pairs whose ground-truth overlap is >= this (null: every pair)
  augment:
    enabled: true       # DPVO's colour jitter / grayscale / invert / zoom, seeded from the clip's generator

model:
  iterations: 10             # 8 iterations on the initial graph, then 2 growing it
  patches_per_image: 8       # few patches
  structure_only_steps: 1    # one warm-up step from random weights
  device: cpu                # the tests and the demo run on CPU

optimizer:
  lr: 8.0e-5           # as DPVO
  weight_decay: 1.0e-6
  grad_clip: 10.0
  schedule: onecycle
  pct_start: 0.01
  anneal_strategy: linear
  div_factor: 25.0
  final_div_factor: 10000.0

loss:
  flow_weight: 0.1
  pose_weight: 10.0
  loop_delta: 1.0

checkpoint:
  every: 2             # often, to exercise resume
  keep: 2

logging:
  tensorboard: true
  progress: true

validation:
  every: 0             # off (configs/finetune.yaml: on); set every, root and sequences to validate
diagnostics:
  every: 0             # off
