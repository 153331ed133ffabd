"""Ground truth of loop pairs: relative poses and depth overlap (``groundtruth``), and the
recall / precision of a built database against it (``evaluation``)."""
