"""Geometric calibration: lines, planes, groove tool frames, cube corners, cylinders, spheres, pivots,
and the flange-mounted laser."""

__all__: list[str] = []
