# Pretraining DPVO from random weights on generated scenes (issue: "a model that has learned").
# The DPVO network unchanged; the sizes are for a 2-core CPU (160x120 clips, few patches).
#   python scripts/make_synthetic.py --out data/pretrain --num-sequences 20 --world mixed --path mixed \
#       --frames 300 --width 160 --height 120 --seed 100
#   nohup python scripts/finetune.py --config configs/pretrain_synthetic.yaml --from-scratch \
#       --data-root data/pretrain --out runs/pretrain --time-limit 120 &
#   (the same command with --resume continues exactly where a time limit or a stop left it;
#   then stage 2, configs/pretrain_synthetic_stage2.yaml)
# Same keys as configs/finetune.yaml (documented there); values here are this recipe's choices.

seed: 0              # master seed
steps: 3000          # optimiser steps (OneCycle spans them; a run can stop and resume at any step)
max_image_width: null  # the data's 160x120
accumulation: 1      # one clip per step (a 2-core CPU); DPVO pretrains at batch 1 too
data_roots: []       # --data-root data/pretrain
loops_db: null       # none: every sequence under --data-root, plain clips (the measured run passed
                     #   --loops data/pretrain_loops.db, which keeps the 16 scenes with loop pairs)
weights: scratch     # random weights with DPVO's structure-only warm-up
out: runs/pretrain   # --out RUN_DIR
force_resume: false  # --force

curriculum_file: curriculum.yaml
curriculum: {kind: constant, w0: 0.0, wF: 0.0}   # DPVO's loss only: no loop loss while pretraining

sampling:
  num_frames: 10              # frames per clip (DPVO 15): 8 initial + 2 added during the iterations
  loop_clip_share: 0.0        # plain DPVO clips only (DPVO's pretraining)
  min_gt_overlap: 0.5
  augment:
    enabled: true             # DPVO's augmentation

model:
  iterations: 10             # update/BA iterations per clip (DPVO 18)
  patches_per_image: 12      # patches per frame (DPVO 80 at 640x480; fewer for CPU speed)
  structure_only_steps: 200  # DPVO's warm-up, poses held at the truth (DPVO: 1000 of 240k steps)
  device: auto               # CUDA when available, else CPU

optimizer:
  lr: 2.0e-4           # peak lr, above DPVO's 8e-5: far fewer steps than DPVO's 240k
  weight_decay: 1.0e-6 # DPVO
  grad_clip: 10.0      # DPVO
  schedule: onecycle   # DPVO's OneCycle
  pct_start: 0.02      # rise over the first 60 steps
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
