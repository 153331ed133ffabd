# Streaming visual odometry (autoloop.inference.VOConfig): DPVO's config/fast.yaml (fewer patches, smaller windows).
# Every key is documented in autoloop/inference/config.py; unknown keys are rejected.
#   vo = VisualOdometry(net, load_config(VOConfig, "configs/vo/fast.yaml"), intrinsics)
buffer_size: 4096          # keyframe capacity of the pose/patch buffers (BUFFER_SIZE)
patches_per_frame: 48      # patches drawn per frame (PATCHES_PER_FRAME)
removal_window: 16         # edges of patches older than n - 16 keyframes are dropped (REMOVAL_WINDOW)
optimization_window: 7     # BA frees poses [max(1, n - 7), n) (OPTIMIZATION_WINDOW)
patch_lifetime: 11         # new frame <- patches of 10 previous keyframes; its patches -> last 11 (PATCH_LIFETIME)
keyframe_index: 4          # removal candidate k = n - 4 (KEYFRAME_INDEX)
keyframe_thresh: 15.0      # remove k if mean flow k-1 <-> k+1 < 15 px at 1/4 resolution (KEYFRAME_THRESH)
keyframe_flow_beta: 0.5    # keyframe flow = 0.5 full-motion + 0.5 translation-only flow
motion_model: DAMPED_LINEAR  # DAMPED_LINEAR | CONSTANT_POSE (MOTION_MODEL)
motion_damping: 0.5        # extrapolate 0.5 x last relative motion x timestamp-gap ratio (MOTION_DAMPING)
centroid_sel_strat: RANDOM # RANDOM | GRADIENT_BIAS patch centres (CENTROID_SEL_STRAT)
precision: auto            # auto | fp32 | bf16 | fp16 (auto: fp16 on CUDA; bf16 on CPUs with native bf16 (AMX), else fp32)
init_frames: 8             # keyframes before the first optimisation
init_iterations: 12        # update rounds at initialisation
final_iterations: 12       # update rounds in finish()
iterations_per_frame: 1    # update rounds per new keyframe after initialisation (upstream: 1)
motion_probe_thresh: 2.0   # before init, skip frames whose probe median flow correction < 2 px (1/4 res)
feature_memory: 36         # frames in the feature ring buffers
ba_iterations: 2           # Gauss-Newton iterations per BA call
ba_lmbda: 0.0001           # inverse-depth damping in BA
ba_ep: 1.0                 # pose damping in BA
ba_max_residual: 128.0     # BA ignores edges with a residual norm >= 128 px (1/4 res)
