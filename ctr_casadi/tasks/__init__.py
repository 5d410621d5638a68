"""Tasks composed from the same graph: inverse kinematics, tip-force constrained planning,
pre-curvature design and design-parameter sweeps."""
