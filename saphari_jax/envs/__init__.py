"""Tasks: each a small stateless module building a `saphari_jax.rollout.Env`."""
