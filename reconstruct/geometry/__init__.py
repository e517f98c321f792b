"""Floor 0, geometry: the problem contract, the turntable model, projections, rotations, alignment
and the propagation of a covariance to derived quantities. Imports nothing else of ours."""
