"""Mesh raycasting (open3d) into posed RGB-D frames; depth-noise models arrive with evaluation."""
