"""The two methods of Žefran & Kumar: the exponential-map spline (and the
geodesic path), and minimum-acceleration motions with their discretisation
schemes (Hermite, rotation-only Hermite, finite differences) and the split
solve. Built on the model, solver, linear-algebra and Lie-group layers.
"""
