"""The statistical body: the shape space (eigenmatrix) and its model file, the skeleton's degrees
of freedom, forward kinematics with twists, linear blend skinning, the rig and its bone frames,
the MakeHuman corpus and the model build, named poses and pose helpers, the project's own
motions, BVH retargeting, and the person (a model's shape plus the views it was fitted to).
Model frame: metres, Z up, the person faces -Y. Imports only `core.io` and `core.errors`."""
