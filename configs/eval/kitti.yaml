# KITTI odometry evaluation (autoloop.data.benchmarks.kitti.KittiConfig), as DPVO's evaluate_kitti.py.
#   python scripts/eval.py --dataset kitti --root /data/kitti/dataset
# Layout: <root>/sequences/NN/{image_2/*.png, calib.txt, times.txt}, <root>/poses/NN.txt
sequences: ["00", "01", "02", "03", "04", "05", "06", "07", "08", "09", "10"]  # the 11 with public GT
stride: 2                 # DPVO's default for KITTI: every 2nd frame
calibration: null         # null = row P2 of the sequence's calib.txt (elements 0, 5, 2, 6; rectified, no distortion)
calibration_override_file: autoloop_calibration.txt  # per-sequence file that wins when present (synthetic data only)
crop: null                # no fixed crop
multiple: 4               # crop right/bottom to multiples of 4 (DPVO), e.g. 1241x376 -> 1240x376
depth_folder: depth_autoloop  # side folder of <image stem>.npy z-depth (generated sequences only)
association_max_diff: 0.01    # s; frames and GT share times.txt, so matches are exact
camera: image_2           # left colour camera (DPVO's choice)
ground_truth_frame: camera    # camera = poses/NN.txt (cam0) moved by the rectified baseline to image_2; cam0 = as published
vo_time: index           # the motion model's clock: frame index, gap ratio 1 (upstream evaluate_kitti.py); index | timestamp
convention_check: true    # also score trial 0 under the other frame convention; fail, naming it, if that fits clearly better
