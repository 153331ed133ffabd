# TUM RGB-D evaluation (autoloop.data.benchmarks.tum.TumConfig), as DPVO's evaluate_tum.py (freiburg1).
#   python scripts/eval.py --dataset tum --root /data/tum
# Layout: <root>/rgbd_dataset_freiburg1_<name>/{rgb.txt, rgb/*.png, groundtruth.txt}
sequences: [rgbd_dataset_freiburg1_360, rgbd_dataset_freiburg1_desk, rgbd_dataset_freiburg1_desk2,
            rgbd_dataset_freiburg1_floor, rgbd_dataset_freiburg1_plant, rgbd_dataset_freiburg1_room,
            rgbd_dataset_freiburg1_rpy, rgbd_dataset_freiburg1_teddy, rgbd_dataset_freiburg1_xyz]
stride: 1                 # every frame (DPVO)
# freiburg1 colour camera from the TUM RGB-D site: fx fy cx cy k1 k2 p1 p2 k3 (OpenCV order)
calibration: "517.3 516.5 318.6 255.3 0.2624 -0.9531 -0.0054 0.0026 1.1633"
# (other TUM cameras, e.g. with --dataset-set calibration=...: freiburg2 "520.9 521.0 325.1 249.7 0.2312 -0.7849
#  -0.0033 -0.0001 0.9172", freiburg3 "535.4 539.2 320.1 247.6" (no distortion); the paper evaluates fr1 only)
calibration_override_file: autoloop_calibration.txt  # per-sequence file that wins when present (synthetic data only)
crop: [8, 8, 16, 16]      # top, bottom, left, right after undistortion: 640x480 -> 608x464 (DPVO)
multiple: 16              # then right/bottom to multiples of 16 (608x464 already are)
depth_folder: depth_autoloop  # side folder of <image stem>.npy z-depth (generated sequences only)
association_max_diff: 0.01    # s; evo's default for TUM (GT 100 Hz, images 30 Hz)
image_list: rgb.txt       # 'timestamp rgb/<timestamp>.png' lines
ground_truth_file: groundtruth.txt  # 'timestamp tx ty tz qx qy qz qw' (colour camera, camera-to-world)
vo_time: timestamp       # the motion model's clock: the images' seconds (upstream evaluate_tum.py); index | timestamp
