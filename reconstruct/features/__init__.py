"""Floor 2, features: image reading, tracks and segments files, the trackers. Uses geometry and
output."""
