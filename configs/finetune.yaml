# Fine-tuning run (autoloop.train.config.TrainConfig): the paper's and DPVO's settings
# (README, "Training hyperparameters": every value with its source).
#   python scripts/finetune.py --config configs/finetune.yaml --data-root DATA --loops loops.db --weights dpvo.pth
# Every key can be overridden with --set KEY=VALUE (e.g. --set optimizer.lr=1e-4); unknown keys are errors.

seed: 0              # master seed: random init, clip stream, the forward's randomness, the agent
steps: 3360          # optimiser steps (AutoLoop paper: 3,360)
max_image_width: null  # shrink clips wider than this (px) before the forward; null = data resolution (DPVO)
image_scale: 1.0     # then resize clips by this factor, as the VO's image_scale resizes its frames (1 = DPVO)
accumulation: 8      # clips per step on each process; effective batch = accumulation x processes = 8 (paper:
                     #   3.36K steps at batch 8); under torchrun --nproc_per_node 8 set accumulation=1 (the same run)
data_roots: []       # dataset roots (TartanAir layout); --data-root DIR on the command line
loops_db: null       # loop database from scripts/precompute_loops.py; --loops FILE
weights: null        # REQUIRED: --weights dpvo.pth (or an AutoLoop checkpoint, strict keys), or --from-scratch
                     #   (weights: scratch: random weights + structure-only warm-up); null is refused
out: runs/finetune   # run folder; --out RUN_DIR
force_resume: false  # resume although config/data differ from the checkpoint's; --force

# w_loop curriculum: the keys of curriculum_file (looked up beside this file), then the
# curriculum: keys below override single values (e.g. kind: cosine for an ablation)
curriculum_file: curriculum.yaml
curriculum: {}       # e.g. {kind: constant, w0: 0.5}; see configs/curriculum.yaml for every key

sampling:            # the clip sampler (autoloop.sampling.SamplingConfig)
  num_frames: 15              # frames per clip (DPVO 15); a loop clip puts num_frames//2 around a, the rest around b (>= 6)
  loop_clip_share: 1.0        # share of loop clips (>= 1 database pair, loop loss), the paper's "all loss signals present";
                              #   < 1 adds plain DPVO clips without loop loss (an ablation)
  exclude_dpvo_test: true     # exclude DPVO's 32 held-out TartanAir test trajectories (path suffix scene/scene/Easy/P011 ...)
  exclude: []                 # more sequences to exclude, as path suffixes or names under a root
  min_gt_overlap: 0.5         # keep only pairs whose stored ground-truth overlap is >= this (null: no overlap filter)
  allow_missing_sequences: false  # false: a database sequence missing from the data (or with another frame count / intrinsics) is an error
  walk_min_flow: 10.0         # DPVO walk band, lower end: mean induced flow in px at 640x480 (scaled with the image size)
  walk_max_flow: 75.0         # DPVO walk band, upper end (px at 640x480)
  plain_start_margin: 65      # plain clips start at a frame i < N - 65 (DPVO); first half for shorter sequences
  graph_stride: 16            # frame-graph depth grid stride at 640x480 (DPVO 16: a 30x40 grid), scaled with the image size
  graph_max_flow: 1600.0      # per-point flow clamp, full-res px at 640x480 (DPVO 100 grid px x 16)
  graph_min_valid: 0.7        # a pair is infinitely far when < 70 % of its grid points project in front of the camera
  graph_max_distance: 256.0   # pairs farther than this (px at 640x480, DPVO 256) are not stored in the graph cache
  graph_cache_dir: null       # null: cache beside the data (<sequence>/.autoloop_frame_graph.npz); or a folder for read-only data
  augment:
    enabled: true             # DPVO's augmentation on/off
    color_prob: 0.5           # probability of the shared colour branch (jitter, grayscale, invert) per clip
    brightness: 0.4           # brightness factor ~ U(1 - 0.4, 1 + 0.4)
    contrast: 0.4             # contrast factor ~ U(0.6, 1.4), blended with the clip's mean gray
    saturation: 0.4           # saturation factor ~ U(0.6, 1.4)
    hue: 0.0637               # hue shift ~ U(-h, h) turns (DPVO 0.2 / 3.14)
    grayscale_prob: 0.1       # inside the colour branch: probability of grayscale
    invert_prob: 0.1          # inside the colour branch: probability of inverting (255 - x)
    zoom_prob: 0.8            # probability of a zoom per clip
    max_zoom_log2: 0.5        # zoom factor 2^U(0, 0.5), then a centre crop back to the input size

model:
  iterations: 18             # update/BA iterations per clip (DPVO: 18)
  patches_per_image: 80      # patches per frame (DPVO: 80)
  structure_only_steps: 1000 # from random weights only: poses held at the truth (DPVO: 1000)
  device: auto               # auto (cuda:LOCAL_RANK if available, else cpu) | cpu | cuda | cuda:N

optimizer:
  lr: 8.0e-5               # peak learning rate: DPVO's (the paper gives none). OneCycle re-warms from lr/25 over
                           #   the first 1 % of steps on the converged model: this project's choice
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
  loop_delta: 1.0      # Huber threshold of the loop loss (this project's choice; the paper gives none)
  loop_iterations: final  # final: the loop loss on the last iteration (the paper's reading); all: summed over
                          #   iterations >= 2 as DPVO weights its pose loss (an ablation; see README, diagnostics)

checkpoint:
  every: 500           # steps between checkpoints (and one after the last step)
  keep: 3              # newest checkpoints kept

logging:
  tensorboard: true    # RUN_DIR/tensorboard/
  progress: true       # tqdm bar (--no-progress)

validation:            # VO on held-out sequences inside the run (the paper watches it: overfitting after step 420)
  every: 140           # validate after every 140 steps and after the last (24 validations); 0 = off
  dataset: tartanair   # reader of the held-out sequences
  root: null           # null: the first data root, where DPVO's 32 held-out test trajectories live (excluded from training)
  sequences: []        # names under the root; [] = the dataset config's list (tartanair: DPVO's 32 test trajectories)
  trials: 1            # VO runs per sequence (median); eval.py's final numbers use 5
  vo_config: configs/vo/default.yaml   # DPVO's default VO
  vo_overrides: []     # KEY=VALUE overrides of the VO config
  max_frames: null     # only the first N frames of each sequence (cheaper validations); null = all

diagnostics:           # per-term gradient norms and cosines (autoloop/train/diagnostics.py)
  every: 20            # on every 20th step: one extra backward per loss term; 0 = off
