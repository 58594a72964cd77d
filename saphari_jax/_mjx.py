"""`mujoco.mjx`, imported without the "Failed to import warp" lines it prints when the
optional MuJoCo Warp packages are absent (they are not needed: the project uses MJX's JAX
implementation)."""

import contextlib
import io

with contextlib.redirect_stdout(io.StringIO()):
    from mujoco import mjx  # noqa: F401
