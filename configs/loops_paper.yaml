# The loop database exactly as the paper describes it: a plain cosine threshold of 0.75 on the
# global descriptors and no overlap-estimate filter (configs/loops.yaml documents every value;
# keys not listed here keep those defaults).
#   python scripts/precompute_loops.py --root DATA --out loops.db --config configs/loops_paper.yaml

retrieval:
  min_similarity: 0.75          # the paper's threshold ...
  calibrate_similarity: false   # ... on the raw cosine similarity, not the calibrated one

verification:
  min_overlap_estimate: 0.0     # no overlap-estimate filter: RANSAC inliers (>= 30) decide alone
