# The curriculum ablation on generated revisit scenes (scripts/ablate.py --train-config; README,
# "The curriculum ablation"): fine-tuning a network pretrained on generated scenes
# (configs/pretrain_synthetic*.yaml) with the loop loss, at the pretraining's sizes (160x120,
# 12 patches per frame) so that one arm and seed costs minutes on a 2-core CPU. scripts/ablate.py
# sets steps, seed and the curriculum of each arm; everything else is the same for every arm.
#   python scripts/ablate.py --weights MODEL --train-config configs/ablation_synthetic.yaml \
#       --data-root data/ablation_train --loops data/ablation_train_loops.db --heldout data/ablation_heldout ...
# Same keys as configs/finetune.yaml (documented there); values here are this recipe's choices.

seed: 0              # master seed (ablate.py: the run's seed, so every arm of a seed sees the same clips)
steps: 150           # optimiser steps (ablate.py --steps): the agent first trains at step 90 (64 samples
                     #   needed, a round every 30 steps) and explores over the first 200 (curriculum.yaml)
max_image_width: null  # the data's 160x120
accumulation: 1      # one clip per step (a 2-core CPU)
data_roots: []       # ablate.py --data-root (revisit scenes: make_synthetic.py --path revisit)
loops_db: null       # ablate.py --loops (precompute_loops.py over those scenes)
weights: null        # ablate.py --weights (the pretrained network)
out: runs/ablation   # ablate.py sets one folder per arm and seed
force_resume: false

curriculum_file: curriculum.yaml
curriculum: {}       # ablate.py sets each arm's kind (and w0, wF): ddpg, none, constant-w0, constant-1, linear, cosine

sampling:
  num_frames: 10              # 5 frames around each loop frame: 8 optimised together, 2 added
  loop_clip_share: 1.0        # every clip has a loop pair (the paper: all three losses present)
  min_gt_overlap: 0.5         # the database's ground-truth loop definition
  augment:
    enabled: true             # DPVO's augmentation

model:
  iterations: 10             # update/BA iterations per clip (pretraining stage 1's)
  patches_per_image: 12      # patches per frame, as pretrained
  structure_only_steps: 0    # pretrained weights: the poses are free from the first step
  device: auto               # CUDA when available, else CPU

optimizer:
  lr: 2.0e-5           # peak lr: below the pretraining's last stage (5e-5), for a short fine-tuning
  weight_decay: 1.0e-6 # DPVO
  grad_clip: 10.0      # DPVO
  schedule: onecycle   # DPVO's OneCycle
  pct_start: 0.05      # rise over the first 5 % of steps
  anneal_strategy: linear
  div_factor: 25.0
  final_div_factor: 10000.0

loss:
  flow_weight: 0.1     # DPVO
  pose_weight: 10.0    # DPVO
  loop_delta: 1.0      # Huber threshold of the loop loss (configs/finetune.yaml)
  loop_iterations: final  # the loop loss on the last iteration (the paper's reading)

checkpoint:
  every: 50            # a stopped arm resumes from its last checkpoint
  keep: 2

logging:
  tensorboard: true
  progress: false

validation:
  every: 0             # off: ablate.py evaluates each arm after its run
diagnostics:
  every: 25            # per-term gradient norms and cosines every 25 steps (why arms differ, or do not)
