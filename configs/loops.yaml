# Offline loop-closure database (python scripts/precompute_loops.py --config configs/loops.yaml).
# Every value changes the pairs a build produces, so the resolved config is stored in the
# database and a database built with another one is refused unless --force.
# Paper values: buffer 2000, similarity 0.75, 32 clusters, 30 inliers.
# Two choices here differ from the paper's plain description, on purpose:
#  * the 0.75 threshold is applied to a CALIBRATED similarity (0 = unrelated frames, 1 = a view
#    calibration_gap frames away, measured on the data), not to the raw cosine, whose scale depends
#    on the descriptor backend (retrieval.calibrate_similarity);
#  * a verified pair ALSO needs an overlap estimate >= 0.75 (verification.min_overlap_estimate).
# The paper's plain cosine threshold without the overlap filter: configs/loops_paper.yaml, or
#   --set retrieval.calibrate_similarity=false --set verification.min_overlap_estimate=0

features:                       # SIFT (OpenCV), extracted once per frame, reused everywhere
  max_keypoints: 1000           # strongest keypoints kept per frame; 136 B each in the ring buffer
  image_scale: 1.0              # resize before SIFT (1.0 = native); keypoints mapped back to native pixels
  n_octave_layers: 3            # SIFT layers per octave (OpenCV default)
  contrast_threshold: 0.04      # SIFT contrast threshold (OpenCV default)
  edge_threshold: 10.0          # SIFT edge threshold (OpenCV default)
  sigma: 1.6                    # SIFT base Gaussian sigma (OpenCV default)

descriptor:                     # global descriptor for retrieval
  backend: vlad-sift            # vlad-sift (no weights) | netvlad (EfficientNet-B0 + NetVLAD, needs weights)
  num_clusters: 32              # VLAD / NetVLAD clusters (paper: 32)
  codebook_frames: 48           # frames sampled evenly over the dataset to fit the codebook
  codebook_samples_per_frame: 400  # local descriptors drawn per sampled frame for k-means
  kmeans_iterations: 25         # Lloyd iterations (k-means++ start)
  seed: 0                       # seed of codebook sampling and k-means
  power: 0.5                    # VLAD power normalisation exponent (0.5 = signed square root)
  weights: null                 # netvlad: torchvision EfficientNet-B0 ImageNet state dict (or --weights FILE)
  netvlad_weights: null         # netvlad: optional NetVLAD layer state dict; null = k-means centres
  netvlad_input_size: [320, 240]  # netvlad: backbone input (width, height)
  netvlad_stages: 8             # netvlad: EfficientNet feature stages run (8 = 320-channel stride-32 map)
  netvlad_alpha: 30.0           # netvlad: soft-assignment sharpness when centres come from k-means

retrieval:                      # similarity search against a ring buffer
  buffer_size: 2000             # most recent frames searched (paper: 2000)
  min_similarity: 0.75          # candidate threshold (paper: 0.75): on the calibrated similarity when
                                #   calibrate_similarity is true, on the raw cosine when false
  min_frame_gap: 50             # j - i below this are temporal neighbours, not loops (also the GT loop gap)
  top_k: 3                      # candidates per query (peaks along i, nms_radius apart)
  nms_radius: 8                 # non-maximum suppression radius in (i, j), frames
  block_size: 64                # queries gathered before suppression + verification
  calibrate_similarity: true    # threshold the calibrated similarity (0 unrelated, 1 = view calibration_gap away);
                                #   false = the paper's plain cosine threshold
  calibration_gap: 6            # frame gap of the calibration's same-place reference pairs

verification:                   # SIFT matching + RANSAC
  ratio: 0.8                    # Lowe ratio test (both directions, mutual nearest neighbours)
  min_inliers: 30               # RANSAC inliers to accept a pair (paper: 30)
  ransac_threshold: 1.0         # RANSAC threshold, pixels
  ransac_confidence: 0.999      # RANSAC confidence
  min_overlap_estimate: 0.75    # a pair also needs this share of i carried inside j by the inliers'
                                #   homography (GT-free overlap estimate); 0 = no overlap filter (the paper)
  max_attempts_per_block: 32    # verifications per block of queries at most

ground_truth:                   # ground-truth fields and evaluation (sequences with poses / depth)
  min_overlap: 0.5              # a ground-truth loop needs this overlap (and j - i >= min_frame_gap)
  depth_tolerance: 0.05         # relative depth agreement for the overlap
  overlap_stride: 4             # pixel stride of the grid of i's pixels used for the overlap
  filter_min_overlap: null      # drop pairs with GT overlap below this (--gt-filter X); null keeps all
  evaluate: true                # measure recall against ground-truth loops (needs poses and depth)
  recall_query_stride: 4        # every k-th query frame is checked for ground-truth loops
