# Pretraining, stage 2: DPVO's own clip length on the stage-1 weights (configs/pretrain_synthetic.yaml).
# Stage 1 trains on 10-frame clips: 8 frames optimised together from identity, then only 2 frames
# added the way streaming VO adds every frame, so the hand-over of scale to new frames (what a
# 200-frame VO run does 190 times, and where its error came from: README, scale drift) is barely
# trained. Stage 2 is DPVO's 15 frames (8 + 7 added) and 18 iterations, at a lower peak lr.
#   nohup python scripts/finetune.py --config configs/pretrain_synthetic_stage2.yaml \
#       --weights runs/pretrain/model.pth --data-root data/pretrain --out runs/pretrain_stage2 --time-limit 95 &
#   (--resume continues exactly; about 10-12 s per step on a 2-core CPU, ~3.5x stage 1's step)
# Same keys as configs/finetune.yaml (documented there); values here are this recipe's choices.

seed: 0              # master seed
steps: 500          # optimiser steps (OneCycle spans them; a run can stop and resume at any step)
max_image_width: null  # the data's 160x120
accumulation: 1      # one clip per step (a 2-core CPU); DPVO pretrains at batch 1 too
data_roots: []       # --data-root data/pretrain
loops_db: null       # none: every sequence under --data-root, plain clips (the measured run passed
                     #   --loops data/pretrain_loops.db, which keeps the 16 scenes with loop pairs)
weights: null        # REQUIRED: --weights runs/pretrain/model.pth (stage 1's model)
out: runs/pretrain   # --out RUN_DIR
force_resume: false  # --force

curriculum_file: curriculum.yaml
curriculum: {kind: constant, w0: 0.0, wF: 0.0}   # DPVO's loss only: no loop loss while pretraining

sampling:
  num_frames: 15              # frames per clip (DPVO 15): 8 initial + 7 added during the iterations
  loop_clip_share: 0.0        # plain DPVO clips only (DPVO's pretraining)
  min_gt_overlap: 0.5
  augment:
    enabled: true             # DPVO's augmentation

model:
  iterations: 18             # update/BA iterations per clip (DPVO 18)
  patches_per_image: 12      # patches per frame (DPVO 80 at 640x480; fewer for CPU speed)
  structure_only_steps: 0    # no warm-up: the stage-1 weights already move the poses
  device: auto               # CUDA when available, else CPU

optimizer:
  lr: 1.0e-4           # stage 2 peak lr
  weight_decay: 1.0e-6 # DPVO
  grad_clip: 10.0      # DPVO
  schedule: onecycle   # DPVO's OneCycle
  pct_start: 0.05      # rise over the first 25 steps
  anneal_strategy: linear
  div_factor: 25.0
  final_div_factor: 10000.0

loss:
  flow_weight: 0.1     # DPVO
  pose_weight: 10.0    # DPVO
  loop_delta: 1.0      # unused (w_loop = 0)

checkpoint:
  every: 100           # a checkpoint every ~5 minutes on a 2-core CPU
  keep: 3

logging:
  tensorboard: true
  progress: true
