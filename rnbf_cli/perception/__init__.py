"""Floor segmentation: which depth pixels are ground, so the ground is not an obstacle."""
