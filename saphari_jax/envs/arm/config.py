"""The arm pushing task's names and constants, `ArmConfig`, and the arm's addresses in a model.

Positions are in the paper's robot base frame (the arm's base at the origin, table top
z = 0). Precision follows `jax_enable_x64` as in `envs.pushing` (default float64).
"""

import dataclasses
from typing import NamedTuple

import jax
import mujoco
import numpy as np

from saphari_jax.envs import scene as scenes
from saphari_jax.envs._validate import FieldChecker

X_START = np.array([-0.5459, -0.0144, 0.0501])  # m, x_t0 of the paper
X_GOAL = np.array([-0.5087, 0.4232, 0.0501])  # m, x_tN of the paper
N_ARM = 7
ARM_JOINTS = tuple(f"j{i}" for i in range(1, N_ARM + 1))
# Tool orientation held by the controller (columns = tool axes in world): link7 x along -x1,
# y along +x2, flange z down, so the two spheres lie along x1 and the flat face looks along
# +x2. (The other choice, x along +x1, runs j7 into its limit on the way to the goal.)
R_DES = np.diag([-1.0, 1.0, -1.0])
# Elbow-up posture the IK starts from and pulls towards in its null space.
Q_REST = np.array([0.0, 0.6, 0.0, -1.4, 0.0, 1.1, 0.0])  # rad

_SOLVERS, _CONES = scenes.SOLVERS, scenes.CONES
_PRECISIONS = ("float32", "float64")
CONTROLLERS = ("projected", "actuators")


@dataclasses.dataclass(frozen=True)
class ArmConfig(scenes.SceneFields):
    """Scene, controller, rates and solver of the arm pushing task (`envs.scene`)."""

    scene: str = "edge"  # "edge" (box along a fenced table edge, default) or "cube" (envs.scene)
    box_mass: float | None = None  # kg, (0, 50]; None: the scene's (edge 0.5, cube 2.0)
    box_friction: float | None = None  # box-table, pusher-box, box-fence, (0, 2]; None: the scene's
    with_box: bool = True  # False: the box waits aside and the pusher cannot touch it
    x_start: tuple = tuple(X_START)  # m, (3,) pusher start; the box is placed ahead of it
    x_goal: tuple = tuple(X_GOAL)  # m, (3,) goal; the straight start-goal line must be reachable
    kappa_v: float = 40.0  # N s/m, [0, 1000]; default damping for policies (not used by step)
    k_rot: float = 30.0  # N m/rad, (0, 1000], tool orientation stiffness
    d_rot: float = 1.0  # N m s/rad, [0, 100], tool orientation damping
    d_null: float = 1.0  # N m s/rad, [0, 100], null-space joint damping
    pinv_damping: float = 0.01  # lambda of the damped pseudo-inverse, (0, 1]
    dt: float = 0.01  # s, control period (100 Hz), (0, 0.1]
    n_substeps: int = 5  # physics steps per control step (5 -> 2 ms, 500 Hz), [1, 100]
    duration: float = 10.0  # s, rollout length; n_steps = round(duration / dt), (0, 100]
    solver: str = "newton"  # "newton" or "cg"
    iterations: int = 4  # constraint solver iterations, [1, 100]
    ls_iterations: int = 8  # line-search iterations, [1, 100]
    tolerance: float = 1e-6  # solver early-exit tolerance, [0, 1)
    cone: str = "elliptic"  # "elliptic" or "pyramidal" friction cone
    precision: str = "float64"  # "float32" or "float64" (the caller must enable x64)
    bound: float = 5.0  # m, |x| beyond this counts as diverged, (0, 100]
    # "projected": tau computed in JAX at every substep (null-space damping, full bias
    # compensation; MJX only); "actuators": the same impedance run by MuJoCo actuators
    # (`envs.arm.model`), identical in MJX and native MuJoCo, required by the native backend
    controller: str = "projected"
    # XLA on CPU runs this scene's substep scan nested in the rollout scan ~10x slower than
    # the same substeps unrolled without vmap (measured 192 vs 1916 substeps/s), at ~3-5x
    # the compile time (20-35 s vs ~100 s). Under vmap both are slow (97 vs 186 at batch 1,
    # 49 vs 58 in total at batch 16; benchmarks/probe_arm.py), so the scan stays the
    # default (compact graph, GPUs).
    unroll_substeps: bool = False  # True: unroll the n_substeps physics steps in Python
    ik_tol: float = 1e-4  # m (and rad), IK residual accepted as reached, (0, 0.01]
    limit_margin: float = 0.05  # rad, IK solutions must stay this far inside the joint ranges, [0, 0.5]

    @property
    def n_steps(self) -> int:
        return int(round(self.duration / self.dt))

    @property
    def timestep(self) -> float:
        return self.dt / self.n_substeps  # s, physics step

    def validate(self) -> "ArmConfig":
        """Raises ValueError naming the first field out of its allowed range."""
        c = FieldChecker(self, "ArmConfig")
        check, num, integer = c.check, c.num, c.integer
        point = c.point

        self.check_scene(c)
        check("with_box", isinstance(self.with_box, bool), "True or False")
        point("x_start")
        point("x_goal")
        num("kappa_v", 0, 1000, lo_open=False)
        num("k_rot", 0, 1000)
        num("d_rot", 0, 100, lo_open=False)
        num("d_null", 0, 100, lo_open=False)
        num("pinv_damping", 0, 1)
        num("dt", 0, 0.1)
        integer("n_substeps", 1, 100)
        num("duration", 0, 100)
        check("duration", self.n_steps >= 1, "at least one control period dt")
        check("solver", self.solver in _SOLVERS, sorted(_SOLVERS))
        integer("iterations", 1, 100)
        integer("ls_iterations", 1, 100)
        v = self.tolerance
        check("tolerance", isinstance(v, (int, float)) and 0 <= v < 1, "[0, 1)")
        check("cone", self.cone in _CONES, sorted(_CONES))
        check("precision", self.precision in _PRECISIONS, list(_PRECISIONS))
        num("bound", 0, 100)
        check("controller", self.controller in CONTROLLERS, list(CONTROLLERS))
        check("unroll_substeps", isinstance(self.unroll_substeps, bool), "True or False")
        num("ik_tol", 0, 0.01)
        num("limit_margin", 0, 0.5, lo_open=False)
        return self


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
