"""Forward solves on the backend's numerics: `solve` (the shape), `solve_tip` (the tip only,
warm-started), `solve_tips` (independent rows at once), and their typed results."""
