"""Synthetic depth for tests and benchmarks: a z-buffer rasterizer, Kinect-like sensor noise,
scenes (floor, wall), synthetic front/back pairs and rendered sequences with their ground truth.
The project's own renderer: fine for tests of mechanism; accuracy numbers also need a held-out
path that this package did not make (docs/design.md, Evaluation)."""
