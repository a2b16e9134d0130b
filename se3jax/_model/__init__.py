"""What a problem is made of: keyframes, metrics, trajectories, ragged batches
and input validation. Built on ``se3jax.lie`` and the solver's RESULTS.
"""
