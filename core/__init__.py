"""Scan to Rig core: pure numpy/scipy, never imports bpy.

Data flows one way: model (shape space, skeleton, skinning) -> energies and derivatives ->
solvers -> personalize / track. I/O sits at the edges and hands plain arrays inward.
Units are metres; the model frame is right-handed, Z up, the person facing -Y.
"""
