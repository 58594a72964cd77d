"""Native-MuJoCo twins of the arm env's parts that only the tests need (float64 NumPy)."""

import mujoco
import numpy as np

from saphari_jax.envs import arm


def native_observe(m: mujoco.MjModel, d: mujoco.MjData, ix: arm.ArmIndices | None = None):
    """(x (3,) m, xd (3,) m/s) of the pusher point at the current qpos/qvel, as the env's observe."""
    ix = ix or arm.arm_indices(m)
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    jp = np.zeros((3, m.nv))
    mujoco.mj_jacSite(m, d, jp, None, ix.site)
    return d.site_xpos[ix.site].copy(), jp @ d.qvel
