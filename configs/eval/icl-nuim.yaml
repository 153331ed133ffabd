# ICL-NUIM evaluation, TUM-compatible release (autoloop.data.benchmarks.icl_nuim.IclNuimConfig),
# as DPVO's evaluate_icl_nuim.py.
#   python scripts/eval.py --dataset icl-nuim --root /data/icl_nuim
# Layout: <root>/living_room_trajK_frei_png/{rgb/*.png, associations.txt, livingRoomK.gt.freiburg}
#         <root>/trajK_frei_png/{rgb/*.png, associations.txt, trajK.gt.freiburg}  (office room)
sequences: [living_room_traj0_frei_png, living_room_traj1_frei_png, living_room_traj2_frei_png,
            living_room_traj3_frei_png, traj0_frei_png, traj1_frei_png, traj2_frei_png, traj3_frei_png]
stride: 2                 # DPVO's default for ICL-NUIM
calibration: calib/icl_nuim.txt  # relative to configs/eval/: 481.20 480.00 319.50 239.50 (see the file for the fy sign)
calibration_override_file: autoloop_calibration.txt  # per-sequence file that wins when present (synthetic data only)
crop: null                # no fixed crop
multiple: 16              # 640x480 stays
depth_folder: depth_autoloop  # side folder of <image stem>.npy z-depth (generated sequences; the release's depth/ PNGs are not used)
association_max_diff: 0.01    # s; frames and GT carry the same frame indices
frame_rate_hz: 30.0       # timestamps = frame index / 30 (the dataset has no clock)
association_file: associations.txt  # 'idx depth/idx.png idx rgb/idx.png'; without it rgb/*.png in numeric order
ground_truth_flip_y: true  # reflect y of world and camera: the files keep POV-Ray's y-up camera (published fy = -480); with it fy = +480
vo_time: index           # the motion model's clock: frame index, gap ratio 1 (upstream evaluate_icl_nuim.py); index | timestamp
association: exact       # exact: each estimate meets its own frame's ground truth; dpvo: upstream's evaluate_icl_nuim.py
                          #   (estimate s*j dated as frame s*j + 1, first ceil(L/s) only); results.md prints both
convention_check: true    # also score trial 0 under the other frame convention; fail, naming it, if that fits clearly better
