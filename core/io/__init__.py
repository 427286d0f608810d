"""Readers and writers, the bottom layer above `core.errors`: depth images and sequences, meshes
and point clouds, BVH motion, camera intrinsics and presets, JSON documents and atomic writes.
They hand plain numpy arrays (metres, OpenCV camera frame) inward and name the file in every
error; nothing here knows the body model."""
