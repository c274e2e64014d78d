"""Turn a DistanceField into files standard tools open: meshes, slices, animations."""
