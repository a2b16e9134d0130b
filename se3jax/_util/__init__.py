"""Foundations with no se3jax imports: trace-time checks, compiled entry points, chunked vmap."""
