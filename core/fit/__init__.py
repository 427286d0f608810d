"""Fitting the body to depth: the point and normal energies with their analytic derivatives, the
Levenberg-Marquardt solver, the fitting problem over shape and poses, person segmentation in
depth images, personalization from a front/back pair or a scan, and body measurements."""
