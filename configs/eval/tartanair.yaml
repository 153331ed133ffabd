# TartanAir evaluation (autoloop.data.benchmarks.tartanair_eval.TartanAirEvalConfig), as DPVO's evaluate_tartan.py.
#   python scripts/eval.py --dataset tartanair --root /data/tartanair              (validation)
#   python scripts/eval.py --dataset tartanair --root /data/tartanair_test --split test
# validation: <root>/<scene>/<scene>/<Easy|Hard>/P###/{image_left/*.png, pose_left.txt}
# test:       <root>/mono/<ME000..MH007>/*.png and <root>/mono/mono_gt/<name>.txt
split: validation         # validation = DPVO's 32 held-out trajectories; test = ECCV 2020 mono ME000-ME007, MH000-MH007
sequences: []             # empty = the split's list (autoloop.data.benchmarks.tartanair_eval)
stride: 1                 # every frame (DPVO)
calibration: "320.0 320.0 320.0 240.0"  # fx fy cx cy at 640x480, no distortion
calibration_override_file: autoloop_calibration.txt  # per-sequence file that wins when present (synthetic data only)
crop: null                # no crop
multiple: 16              # 640x480 stays
depth_folder: depth_autoloop  # side folder of <image stem>.npy; else TartanAir's own depth_left/<stem>_depth.npy
association_max_diff: 0.01    # frames and GT carry the same indices
frame_rate_hz: 1.0        # timestamps = frame index / 1 (DPVO uses frame indices)
vo_time: index           # the motion model's clock: frame index, gap ratio 1 (upstream evaluate_tartan.py); index | timestamp
convention_check: true    # no effect here: the NED -> camera reorder is a proper rotation of world and body, so the ATE is the same either way
