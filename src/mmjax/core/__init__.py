"""The numerical core (JAX): models, control law, observer, references, disturbances, metrics,
the per-channel layout, small linear algebra and fast math, the RK4 step and `rollout`.

Pure functions of arrays and parameter pytrees; imports nothing from the layers above.
"""
