# EuRoC MAV evaluation (autoloop.data.benchmarks.euroc.EurocConfig), as DPVO's evaluate_euroc.py.
#   python scripts/eval.py --dataset euroc --root /data/euroc
# Layout: <root>/<sequence>/mav0/cam0/{data/*.png, data.csv, sensor.yaml}, .../state_groundtruth_estimate0/data.csv
sequences: [MH_01_easy, MH_02_easy, MH_03_medium, MH_04_difficult, MH_05_difficult,
            V1_01_easy, V1_02_medium, V1_03_difficult, V2_01_easy, V2_02_medium, V2_03_difficult]
stride: 2                 # DPVO's default for EuRoC
calibration: null         # null = cam0/sensor.yaml intrinsics + radial-tangential distortion (= DPVO's calib/euroc.txt)
calibration_override_file: autoloop_calibration.txt  # per-sequence file that wins when present (synthetic data only)
crop: null                # no fixed crop
multiple: 16              # crop right/bottom to multiples of 16 (752x480 stays)
depth_folder: depth_autoloop  # side folder of <image stem>.npy z-depth (generated sequences only)
association_max_diff: 0.01    # s; GT is 200 Hz, images 20 Hz
camera: cam0              # camera folder under mav0/
ground_truth_folder: state_groundtruth_estimate0  # body-frame GT; cam0 T_BS is applied to get camera poses
vo_time: index           # the motion model's clock: frame index, gap ratio 1 (upstream evaluate_euroc.py); index | timestamp
convention_check: true    # also score trial 0 under the other frame convention; fail, naming it, if that fits clearly better
ground_truth_frame: camera  # camera: the IMU state moved to cam0 by the T_BS (the imaged camera); body: as published
