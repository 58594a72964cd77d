"""saphari_jax: DS modulation, correlated DMPs and C-PI2 in JAX + MuJoCo MJX."""
