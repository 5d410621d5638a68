"""What a solved equilibrium tells: elastic stability (Jacobi test), sensitivities
(kinematic Jacobian, compliance) by the implicit function theorem, snap maps."""
