"""The tracker: local pose optimisation from the previous frame, stabilised by a pose-database
look-up (features from geodesic extrema of the depth points); its kernels (numpy and numba); the
pose database; and the track file (track.json, track.bvh)."""
