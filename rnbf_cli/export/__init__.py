"""Turn a DistanceField into files standard tools open: meshes, slices, animations."""

# A mesh of what was seen: faces farther than this (m) from every observed point lie in space no
# frame saw, where the field is extrapolation (on 7-Scenes, 78 % of an uncropped mesh's vertices).
# Here, not in run_export.py, so that the CLI's --help names it without importing numpy.
CROP_OBSERVED = 0.15
