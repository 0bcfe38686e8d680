"""Scene data: COLMAP reading, sparse-view splits, downscaling, ground-truth depth."""
