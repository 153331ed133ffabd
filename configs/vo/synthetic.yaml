# Streaming VO for the generated 160x120 scenes (configs/pretrain_synthetic.yaml's size):
# DPVO's fast.yaml, run on the frames upsampled 2x to 320x240 (image_scale), with its pixel
# thresholds scaled to that size, half of 640x480 (every key in autoloop/inference/config.py).
#   python scripts/eval.py ... --config configs/vo/synthetic.yaml
# Why 2x: the network works on a 1/4-resolution grid, 40x30 cells at 160x120; on the upsampled
# frames (80x60 cells) the same weights track with far less scale drift (README, "Upsampled
# frames"). The 160x120 settings of earlier runs: --set image_scale=1 --set keyframe_thresh=3.75
#   --set motion_probe_thresh=0.5 --set ba_max_residual=32
image_scale: 2.0           # frames resized 2x (bilinear) before the VO, intrinsics with them
buffer_size: 4096          # keyframe capacity of the pose/patch buffers (BUFFER_SIZE)
patches_per_frame: 48      # patches drawn per frame (PATCHES_PER_FRAME)
removal_window: 16         # edges of patches older than n - 16 keyframes are dropped (REMOVAL_WINDOW)
optimization_window: 7     # BA frees poses [max(1, n - 7), n) (OPTIMIZATION_WINDOW)
patch_lifetime: 11         # new frame <- patches of 10 previous keyframes; its patches -> last 11 (PATCH_LIFETIME)
keyframe_index: 4          # removal candidate k = n - 4 (KEYFRAME_INDEX)
keyframe_thresh: 7.5       # DPVO's 15 px at 640x480, scaled by 320/640 (1/4 resolution px of the 2x frames)
keyframe_flow_beta: 0.5    # keyframe flow = 0.5 full-motion + 0.5 translation-only flow
motion_model: DAMPED_LINEAR  # DAMPED_LINEAR | CONSTANT_POSE (MOTION_MODEL)
motion_damping: 0.5        # extrapolate 0.5 x last relative motion x timestamp-gap ratio (MOTION_DAMPING)
centroid_sel_strat: RANDOM # RANDOM | GRADIENT_BIAS patch centres (CENTROID_SEL_STRAT)
precision: auto            # auto | fp32 | bf16 | fp16 (auto: fp16 on CUDA; bf16 on CPUs with native bf16 (AMX), else fp32)
init_frames: 8             # keyframes before the first optimisation
init_iterations: 12        # update rounds at initialisation
final_iterations: 12       # update rounds in finish()
iterations_per_frame: 1    # update rounds per new keyframe after initialisation (upstream: 1)
motion_probe_thresh: 1.0   # DPVO's 2 px scaled by 320/640 (1/4 res px)
feature_memory: 36         # frames in the feature ring buffers
ba_iterations: 2           # Gauss-Newton iterations per BA call
ba_lmbda: 0.0001           # inverse-depth damping in BA
ba_ep: 1.0                 # pose damping in BA
ba_max_residual: 64.0      # DPVO's 128 px scaled by 320/640
