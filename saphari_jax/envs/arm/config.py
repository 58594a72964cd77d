"""The arm pushing task's names and constants, `ArmConfig`, and the arm's addresses in a model.

Positions are in the paper's robot base frame (the arm's base at the origin, table top
z = 0). Precision follows `jax_enable_x64` as in `envs.pushing` (default float64).
"""

import dataclasses
from typing import ClassVar, NamedTuple

import jax
import mujoco
import numpy as np

from saphari_jax.config import setting
from saphari_jax.envs import scene as scenes
from saphari_jax.envs.pushing_config import X_GOAL, X_START  # m, the paper's x_t0 and x_tN

N_ARM = 7
ARM_JOINTS = tuple(f"j{i}" for i in range(1, N_ARM + 1))
# Tool orientation held by the controller (columns = tool axes in world): link7 x along -x1,
# y along +x2, flange z down, so the two spheres lie along x1 and the flat face looks along
# +x2. (The other choice, x along +x1, runs j7 into its limit on the way to the goal.)
R_DES = np.diag([-1.0, 1.0, -1.0])
# Elbow-up posture the IK starts from and pulls towards in its null space.
Q_REST = np.array([0.0, 0.6, 0.0, -1.4, 0.0, 1.1, 0.0])  # rad

CONTROLLERS = ("projected", "actuators")


@dataclasses.dataclass(frozen=True)
class ArmConfig(scenes.SceneFields):
    """Scene, rates and solver of the arm pushing task (`envs.scene.SceneFields`), its controller and IK."""

    # the native backend's simulator of this task, "module:class" (`saphari_jax.engine.native.make_simulator`)
    native_simulator: ClassVar[str] = "saphari_jax.envs.arm.native:NativeArm"
    warp_simulator: ClassVar[str] = "saphari_jax.envs.arm.warp:WarpArm"  # MuJoCo Warp (GPU)
    with_box: bool = setting(True, "false: the box waits aside and the pusher cannot touch it", kind="bool",
                             flag=False)
    x_start: tuple = setting(tuple(X_START), "pusher start; the box is placed ahead of it", kind="reals", size=3,
                             unit="m", flag=False)
    x_goal: tuple = setting(tuple(X_GOAL), "goal; the straight start-goal line must be reachable", kind="reals",
                            size=3, unit="m", flag=False)
    k_rot: float = setting(30.0, "tool orientation stiffness", unit="N m/rad", lo=0, hi=1000, lo_open=True,
                           flag=False)
    d_rot: float = setting(1.0, "tool orientation damping", unit="N m s/rad", lo=0, hi=100, flag=False)
    d_null: float = setting(1.0, "null-space joint damping", unit="N m s/rad", lo=0, hi=100, flag=False)
    pinv_damping: float = setting(0.01, "lambda of the damped pseudo-inverse", lo=0, hi=1, lo_open=True,
                                  flag=False)
    # "projected": tau computed in JAX at every substep (null-space damping, full bias
    # compensation; MJX only); "actuators": the same impedance run by MuJoCo actuators
    # (`envs.arm.model`), identical in MJX and native MuJoCo, required by the native backend
    controller: str = setting("projected", "projected (tau in JAX, MJX only) or actuators (the impedance run "
                              "by MuJoCo's actuators; the native backend's)", choices=CONTROLLERS, flag=False)
    # XLA on CPU runs this scene's substep scan nested in the rollout scan ~10x slower than
    # the same substeps unrolled without vmap (measured 192 vs 1916 substeps/s), at ~3-5x
    # the compile time (20-35 s vs ~100 s). Under vmap both are slow (97 vs 186 at batch 1,
    # 49 vs 58 in total at batch 16; benchmarks/probe_arm.py), so the scan stays the
    # default (compact graph, GPUs).
    unroll_substeps: bool = setting(False, "true: unroll the n_substeps physics steps in Python", kind="bool",
                                    flag=False)
    ik_tol: float = setting(1e-4, "IK residual accepted as reached (m, and rad)", unit="m", lo=0, hi=0.01,
                            lo_open=True, flag=False)
    limit_margin: float = setting(0.05, "IK solutions stay this far inside the joint ranges", unit="rad", lo=0,
                                  hi=0.5, flag=False)


class ArmIndices(NamedTuple):
    """Static indices of the arm in the compiled model."""

    qadr: np.ndarray  # (7,) qpos addresses of j1..j7
    dadr: np.ndarray  # (7,) dof addresses of j1..j7
    site: int  # id of the "pusher" site (the controlled point)
    body: int  # id of link7 (the body carrying the pusher)
    jnt_range: np.ndarray  # (7, 2) rad


def enable_precision(config: ArmConfig) -> None:
    """Sets jax_enable_x64 to match `config.precision` (call before building the env)."""
    jax.config.update("jax_enable_x64", config.validate().precision == "float64")


def arm_indices(m: mujoco.MjModel) -> ArmIndices:
    """The arm's joints, pusher site and last link in the compiled model `m`."""
    j = [m.joint(n).id for n in ARM_JOINTS]
    return ArmIndices(
        qadr=np.asarray(m.jnt_qposadr[j]),
        dadr=np.asarray(m.jnt_dofadr[j]),
        site=m.site("pusher").id,
        body=m.body("link7").id,
        jnt_range=np.asarray(m.jnt_range[j]),
    )
