# Synthetic loop scenes (autoloop.data.synthetic.SyntheticConfig); every key is documented there.
#   python scripts/make_synthetic.py --out data/synthetic --config configs/synthetic.yaml
num_sequences: 4
frames: 300
width: 640
height: 480
seed: 0
world: mixed          # room | street | mixed (alternates by sequence index)
path: mixed           # loop | figure8 | back_and_forth | revisit | straight | mixed
speed: null           # metres per frame; null = world default (room 0.1, street 0.25)
laps: 2
camera_height: 1.5
clearance: null       # null = world default (room 1.0 m, street 2.5 m)
wobble: 1.0
trajectory_file: null # e.g. ../shared/data/trajectories/tartanair/office_P000/P000.txt
trajectory_format: tartanair  # tum | kitti | tartanair | euroc (ASL state_groundtruth_estimate0/data.csv, body -> cam0 by T_BS)
trajectory_stride: 1
fit_trajectory: true
trajectory_extent: 16.0
trajectory_up: format
texture_density: 80.0
max_texels: 32000000
png_compression: 1
layout: tartanair     # tartanair | kitti | euroc | tum | icl-nuim (a benchmark's own on-disk layout)
sequence_name: null   # null = default folder name (tartanair: <world>_<path>_<index>; others: the benchmark's i-th sequence)
overwrite: false
