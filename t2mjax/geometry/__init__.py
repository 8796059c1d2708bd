"""Motion format and geometry: the somaskel30 skeleton, heading conventions, the 369-d features, smoothing, kinematics, foot cleanup, metrics, path constraints."""
