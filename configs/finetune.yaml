# Fine-tuning run (autoloop.train.config.TrainConfig): the paper's and DPVO's settings.
#   python scripts/finetune.py --config configs/finetune.yaml --data-root DATA --loops loops.db --weights dpvo.pth
# Every key can be overridden with --set KEY=VALUE (e.g. --set optimizer.lr=1e-4); unknown keys are errors.

seed: 0              # master seed: random init, clip stream, the forward's randomness, the agent
steps: 3360          # optimiser steps (AutoLoop paper: 3,360)
accumulation: 1      # clips per step on each process; effective batch = accumulation x processes
data_roots: []       # dataset roots (TartanAir layout); --data-root DIR on the command line
loops_db: null       # loop database from scripts/precompute_loops.py; --loops FILE
weights: null        # dpvo.pth or an AutoLoop checkpoint (strict); null = random weights + warm-up; --weights
out: runs/finetune   # run folder; --out RUN_DIR
force_resume: false  # resume although config/data differ from the checkpoint's; --force

# w_loop curriculum: the keys of curriculum_file (looked up beside this file), then the
# curriculum: keys below override single values (e.g. kind: cosine for an ablation)
curriculum_file: curriculum.yaml
curriculum: {}       # e.g. {kind: constant, w0: 0.5}; see configs/curriculum.yaml for every key

sampling:            # the clip sampler (autoloop.sampling.SamplingConfig; every key documented there)
  num_frames: 15       # frames per clip (DPVO: 15)
  loop_clip_share: 0.75  # share of loop clips; the rest are plain DPVO clips without loop loss
  min_gt_overlap: 0.5   # train only on pairs whose ground-truth overlap is >= this (null: every pair)
  augment:
    enabled: true       # DPVO's colour jitter / grayscale / invert / zoom, seeded from the clip's generator

model:
  iterations: 18             # update/BA iterations per clip (DPVO: 18)
  patches_per_image: 80      # patches per frame (DPVO: 80)
  structure_only_steps: 1000 # from random weights only: poses held at the truth (DPVO: 1000)
  device: auto               # auto (cuda:LOCAL_RANK if available, else cpu) | cpu | cuda | cuda:N

optimizer:
  lr: 8.0e-5               # peak learning rate (DPVO, paper)
  weight_decay: 1.0e-6     # AdamW weight decay
  grad_clip: 10.0          # global gradient-norm clip (null: none)
  schedule: onecycle       # onecycle (DPVO's OneCycleLR) | constant
  pct_start: 0.01          # OneCycle: share of steps rising to lr
  anneal_strategy: linear  # OneCycle: linear (DPVO) | cos
  div_factor: 25.0         # OneCycle: start lr = lr / div_factor
  final_div_factor: 10000.0  # OneCycle: final lr = start lr / final_div_factor

loss:
  flow_weight: 0.1     # DPVO
  pose_weight: 10.0    # DPVO
  loop_delta: 1.0      # Huber threshold of the loop loss

checkpoint:
  every: 500           # steps between checkpoints (and one after the last step)
  keep: 3              # newest checkpoints kept

logging:
  tensorboard: true    # RUN_DIR/tensorboard/
  progress: true       # tqdm bar (--no-progress)
