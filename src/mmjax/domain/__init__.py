"""The vocabulary every layer shares (standard library only, no JAX, no NumPy).

- `choices`: structural choices (switching law, observer kind, timing mode,
  reference and path kinds) and per-sample result codes, as enums.
- `catalog`: the names, units and descriptions of metrics, trajectory
  signals, drawn quantities, gains, uncertainty scales and statistics.
- `stability`: the Lyapunov condition h (c1 + k) > 1/4, in one place.
- `failure_spec`: the failure-spec language ``"rms_z1_late[theta2] > 1e-4"``.
"""
