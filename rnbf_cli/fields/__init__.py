"""Distance fields behind one interface, `query(points) -> (sdf, grad)`: trained runs and their
snapshots, analytic shapes, and (in eval) ground-truth meshes. Export, eval and control take a
DistanceField and never need to know how it was made."""
