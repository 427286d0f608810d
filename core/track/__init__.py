"""The tracker: its settings (`settings`) and per-run state (`state`); the algorithm (`tracker`:
whole sequences, `frame_tracker`: one frame, `search`: the pose-database look-ups and searches);
its kernels behind one interface (`kernels`), with a numpy and a numba backend; the vertex subsets,
the depth features and the pose database; and the track file (track.json, track.bvh)."""
