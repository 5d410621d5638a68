"""Discretisations of the split-boundary BVP as swappable strategies (`Shooting`,
`Collocation`): each turns a `model.problem.Problem` into a square system g(w) = 0."""
