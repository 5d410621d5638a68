"""The mechanics stated once, symbolically (CasADi SX): the three models' equations, the
order of the transition points (layout), the BVP handed to a discretisation, and the
`Graph` of named `casadi.Function`s built from them. Symbolic only: no numerics here."""
