"""MJX object pushing with a 7-DoF KUKA-LWR-IV+-like arm under Cartesian impedance control.

The scene (`assets/arm.xml`) is the pushing scene of `pushing.py` (table top z = 0, a
0.1 m box, the paper's start and goal) with the floating pusher replaced by an arm whose
base stands at the origin (the paper's robot base frame) and whose flange carries the
same flat two-sphere pusher, pointing down. The controlled point x is the midpoint of the
two sphere centres (site "pusher").

Control (re-evaluated at every physics substep, as the robot's 1 kHz controller does):

    F   = K (x_d - x) - kappa_v xdot                           # Eq. (11)
    M   = k_rot e_R - d_rot omega                              # hold the tool orientation
    tau = J_p^T F + J_r^T M + (I - J^T J^+T)(-d_null qdot) + qfrc_bias
    J^+ = J^T (J J^T + lambda^2 I)^-1                          # damped pseudo-inverse, J (6, 7)

with e_R = 1/2 sum_i R[:, i] x R_des[:, i] (axis * angle for small errors) and qfrc_bias
(gravity, Coriolis, centrifugal) from the current state. Jacobians come from `mjx.jac`.
Each substep runs MuJoCo's step1/step2 split (position and velocity stages, then the
controller, then actuation, acceleration, constraint solve and Euler), so the control
law sees the kinematics of the state it acts on, exactly as `mj_step1`/`mj_step2` do.

`ArmConfig.controller = "actuators"` runs the same Cartesian impedance inside MuJoCo
instead, so that MJX and native MuJoCo (`saphari_jax.native`, which needs it) step the
very same model with open-loop controls held over the control period:

    F   = K (x_d - x) - kappa_v xdot        15 site-transmission actuators on "pusher":
                                             3 feed-forward along e_i (ctrl [K x_d]_i),
                                             3 velocity-gain (ctrl -kappa_v) and 6
                                             length-gain along u_a (ctrl c_a of K, see
                                             envs/_stiffness.py), refsite at the origin
    M   = -k_rot theta_vec - d_rot omega    3 rotational actuators, refsite oriented as
                                             R_DES (theta_vec: MuJoCo's axis-angle of the
                                             tool relative to R_DES; = -e_R to 2nd order)
    tau = J^T [F; M] + g(q) - d_null qdot   gravity by body gravcomp, joint damping d_null

i.e. the damping in the redundant directions is plain joint damping (by a rough estimate it adds
d_null / 0.5^2 ~ 4 N s/m of Cartesian damping next to kappa_v = 40) and Coriolis and
centrifugal torques are not compensated (measured at most 0.11 N m per joint along the
demonstrated reach, 0.08 N m while pushing).

External torques, per control step (dt = n_substeps physics steps):

* ground truth `tau_ext_true`: mean over the substeps of the constraint torques on the arm
  dofs minus their joint-limit part, i.e. the joint torques due to contact;
* estimate `tau_ext` (T_ext of eq. 22), as the real robot makes it from its measured
  joint torques: from M(q) qdd + c(q, qdot) + g(q) = tau + T_ext, the model's torques
  minus the measured ones (= the commanded torques tau, averaged over the period), with
  qdd the finite difference (qdot_{i+1} - qdot_i) / dt over the control period. Sign: the
  torque the environment applies to the joints, as the ground truth (the cost uses
  its norm). With the "actuators" controller, tau = qfrc_actuator (mean over the period)
  + qfrc_passive (gravcomp and damping, the robot's own control torques) and M, c + g and
  qfrc_passive are those of the state the last substep started from, so that the native
  backend can compute the same estimate from the recorded states;
* `f_ext` (Obs.f_ext, for plots and the default cost): the Cartesian contact force on the
  pusher, from the ground-truth torques as the least-squares wrench w with J^T w = tau_c
  (exact, since every contact acts on the last link).

The initial joint configuration is solved at construction by damped least squares
(native MuJoCo) so that the pusher is at `x_start` with the face normal along +x2; the
straight start-goal line is checked the same way, and an unreachable goal or a start
outside the workspace raises ValueError before any rollout.

Precision follows `jax_enable_x64` as in `pushing.py` (default float64).
"""


import dataclasses
import importlib.resources
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from saphari_jax._mjx import mjx
from mujoco.mjx._src import forward as mjx_forward
from mujoco.mjx._src import solver as mjx_solver

from saphari_jax.envs import scene as scenes
from saphari_jax.envs._stiffness import DIRS, stiffness_controls
from saphari_jax.envs._validate import FieldChecker
from saphari_jax.types import Action, Env

X_START = np.array([-0.5459, -0.0144, 0.0501])  # m, x_t0 of the paper
X_GOAL = np.array([-0.5087, 0.4232, 0.0501])  # m, x_tN of the paper
ASSET = "arm.xml"
N_ARM = 7
ARM_JOINTS = tuple(f"j{i}" for i in range(1, N_ARM + 1))
# Tool orientation held by the controller (columns = tool axes in world): link7 x along -x1,
# y along +x2, flange z down, so the two spheres lie along x1 and the flat face looks along
# +x2. (The other choice, x along +x1, runs j7 into its limit on the way to the goal.)
R_DES = np.diag([-1.0, 1.0, -1.0])
# Elbow-up posture the IK starts from and pulls towards in its null space.
Q_REST = np.array([0.0, 0.6, 0.0, -1.4, 0.0, 1.1, 0.0])  # rad
PUSHER_RADIUS = scenes.PUSHER_RADIUS  # m
BOX_ASIDE_XY = np.array([0.35, -0.6])  # m, where the box waits when with_box=False

_SOLVERS, _CONES = scenes.SOLVERS, scenes.CONES
_PRECISIONS = ("float32", "float64")
CONTROLLERS = ("projected", "actuators")
NU_ACTUATORS = 15  # actuators of the "actuators" controller (module docstring)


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
    # (module docstring), identical in MJX and native MuJoCo, required by the native backend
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


class ArmObs(NamedTuple):
    """`rollout.Obs` plus the arm's estimated external joint torques (same first six fields)."""

    x: jax.Array  # (3,) m, pusher point
    xd: jax.Array  # (3,) m/s, pusher point velocity
    xdd: jax.Array  # (3,) m/s^2, filled in by the engine
    f_ext: jax.Array  # (3,) N, Cartesian contact force on the pusher (mean over the last step)
    t: Any = None  # () s, filled in by the engine
    x_obj: Any = None  # (3,) m, box centre
    tau_ext: Any = None  # (7,) N m, estimated external joint torques T_ext (eq. 22)
    tau_ext_true: Any = None  # (7,) N m, contact joint torques (simulation ground truth)


class ArmState(NamedTuple):
    """Physics state of one rollout."""

    data: mjx.Data  # MJX state (box free joint first, then the arm's 7 hinges)
    f_ext: jax.Array  # (3,) N, mean Cartesian contact force on the pusher over the last step
    tau_ext: jax.Array  # (7,) N m, estimated external joint torques (measured - model)
    tau_ext_true: jax.Array  # (7,) N m, mean contact joint torques (ground truth)


class ArmIndices(NamedTuple):
    """Static indices of the arm in the compiled model."""

    qadr: np.ndarray  # (7,) qpos addresses of j1..j7
    dadr: np.ndarray  # (7,) dof addresses of j1..j7
    site: int  # id of the "pusher" site (the controlled point)
    body: int  # id of link7 (the body carrying the pusher)
    jnt_range: np.ndarray  # (7, 2) rad


def asset_path() -> Path:
    """Path of the shipped MJCF scene."""
    return Path(str(importlib.resources.files("saphari_jax.envs") / "assets" / ASSET))


def enable_precision(config: ArmConfig) -> None:
    """Sets jax_enable_x64 to match `config.precision` (call before building the env)."""
    jax.config.update("jax_enable_x64", config.validate().precision == "float64")


def arm_indices(m: mujoco.MjModel) -> ArmIndices:
    j = [m.joint(n).id for n in ARM_JOINTS]
    return ArmIndices(
        qadr=np.asarray(m.jnt_qposadr[j]),
        dadr=np.asarray(m.jnt_dofadr[j]),
        site=m.site("pusher").id,
        body=m.body("link7").id,
        jnt_range=np.asarray(m.jnt_range[j]),
    )


def _rot_error(r: np.ndarray, r_des: np.ndarray, xp=np) -> np.ndarray:
    """(3,) world-frame rotation error from R towards R_des (axis * angle for small errors)."""
    return 0.5 * xp.sum(xp.cross(r.T, r_des.T), axis=0)


def solve_ik(m: mujoco.MjModel, x: np.ndarray, q_seed: np.ndarray, r_des: np.ndarray = R_DES,
             iters: int = 300, margin: float = 0.0) -> tuple[np.ndarray, float, float]:
    """Damped-least-squares IK of the pusher site to (x, R_des), native MuJoCo, float64.

    Joints are clamped `margin` inside their ranges; the null space pulls towards Q_REST.

    Returns:
      (q (7,) rad, position residual m, rotation residual rad).
    """
    ix = arm_indices(m)
    d = mujoco.MjData(m)
    lo, hi = ix.jnt_range[:, 0] + margin, ix.jnt_range[:, 1] - margin
    q = np.clip(np.asarray(q_seed, float).copy(), lo, hi)
    jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    lam2 = 1e-4
    for it in range(iters):
        d.qpos[ix.qadr] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        e = np.concatenate([x - d.site_xpos[ix.site],
                            _rot_error(d.site_xmat[ix.site].reshape(3, 3), r_des)])
        if np.linalg.norm(e[:3]) < 1e-9 and np.linalg.norm(e[3:]) < 1e-9:
            break
        mujoco.mj_jacSite(m, d, jp, jr, ix.site)
        jac = np.vstack([jp[:, ix.dadr], jr[:, ix.dadr]])
        jjt = jac @ jac.T + lam2 * np.eye(6)
        dq = jac.T @ np.linalg.solve(jjt, e)
        null = np.eye(N_ARM) - jac.T @ np.linalg.solve(jjt, jac)
        if it < iters // 2:  # posture pull first, then polish the task residual alone
            dq = dq + 0.1 * null @ (Q_REST - q)
        step = np.linalg.norm(dq)
        if step > 0.2:
            dq *= 0.2 / step
        q = np.clip(q + dq, lo, hi)
    d.qpos[ix.qadr] = q
    mujoco.mj_kinematics(m, d)
    pos_err = float(np.linalg.norm(x - d.site_xpos[ix.site]))
    rot_err = float(np.linalg.norm(_rot_error(d.site_xmat[ix.site].reshape(3, 3), r_des)))
    return q, pos_err, rot_err


def _reach_check(m, config: ArmConfig, n_path: int = 8) -> np.ndarray:
    """IK at x_start (the initial joint configuration) and along the start-goal line.

    Raises ValueError naming x_start or x_goal when a point cannot be reached with the
    tool orientation R_DES inside the joint ranges (minus `limit_margin`).
    """
    x_start, x_goal = np.asarray(config.x_start, float), np.asarray(config.x_goal, float)
    shoulder = np.array([0.0, 0.0, 0.31])
    wrist_offset = 0.178  # m, pusher point to the wrist centre (link6 origin), tool pointing down
    reach = 0.40 + 0.39  # m, shoulder to wrist centre fully stretched

    def fail(name, x, why):
        raise ValueError(
            f"ArmConfig.{name} = {tuple(float(v) for v in x)} is outside the arm's workspace "
            f"(pusher at that point with the face normal along +x2): {why}"
        )

    q = Q_REST.copy()
    for name, x in (("x_start", x_start), ("x_goal", x_goal)):
        dist = np.linalg.norm(x + np.array([0.0, 0.0, wrist_offset]) - shoulder)
        if dist > reach:
            fail(name, x, f"the wrist centre would be {dist:.3f} m from the shoulder, reach {reach:.2f} m")
    q_start = None
    for s in np.linspace(0.0, 1.0, n_path + 1):
        x = x_start + s * (x_goal - x_start)
        q, e_p, e_r = solve_ik(m, x, q, margin=config.limit_margin)
        if e_p > config.ik_tol or e_r > config.ik_tol:
            name = "x_start" if s == 0.0 else "x_goal"
            where = "" if s in (0.0, 1.0) else f" at {s:.0%} of the way from x_start"
            fail(name, x_goal if name == "x_goal" else x_start,
                 f"IK residual {e_p:.2e} m / {e_r:.2e} rad{where} "
                 f"(joint ranges minus {config.limit_margin} rad)")
        if q_start is None:
            q_start = q.copy()
    return q_start


def _add_impedance_actuators(spec: mujoco.MjSpec, config: ArmConfig, sensors: bool) -> None:
    """The "actuators" controller (module docstring): 15 site actuators, gravcomp, joint damping."""
    world = spec.worldbody
    world.add_site(name="ref_world", pos=[0.0, 0.0, 0.0])
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, R_DES.flatten())
    world.add_site(name="ref_tool", pos=[0.0, 0.0, 0.0], quat=quat)

    def site_actuator(name, gear, refsite, gain, bias=None):
        a = spec.add_actuator(name=name, trntype=mujoco.mjtTrn.mjTRN_SITE, target="pusher",
                              refsite=refsite)
        a.gear = gear
        a.gaintype = mujoco.mjtGain.mjGAIN_AFFINE if gain[1:] != [0.0, 0.0] else mujoco.mjtGain.mjGAIN_FIXED
        a.gainprm[:3] = gain
        a.biastype = mujoco.mjtBias.mjBIAS_AFFINE if bias else mujoco.mjtBias.mjBIAS_NONE
        if bias:
            a.biasprm[:3] = bias

    e = np.eye(3)
    for i in range(3):  # force = ctrl, along e_i: ctrl = [K x_d]_i
        site_actuator(f"ff_{i}", list(e[i]) + [0, 0, 0], "ref_world", [1.0, 0.0, 0.0])
    for i in range(3):  # force = ctrl * xdot_i: ctrl = -kappa_v
        site_actuator(f"damp_{i}", list(e[i]) + [0, 0, 0], "ref_world", [0.0, 0.0, 1.0])
    for n, dirs in enumerate(DIRS):  # force = -ctrl * u_a^T x: ctrl = c_a
        site_actuator(f"stiff_{n}", list(e[list(dirs)].sum(0)) + [0, 0, 0], "ref_world", [0.0, -1.0, 0.0])
    for i in range(3):  # torque = -k_rot theta_i - d_rot omega_i (tool axes relative to R_DES)
        site_actuator(f"rot_{i}", [0, 0, 0] + list(e[i]), "ref_tool", [0.0, 0.0, 0.0],
                      bias=[0.0, -config.k_rot, -config.d_rot])
    for i in range(1, N_ARM + 1):
        spec.body(f"link{i}").gravcomp = 1.0
        spec.joint(f"j{i}").damping = [config.d_null, 0.0, 0.0]  # linear term only
    if sensors:  # recorded by mujoco.rollout (native backend): qfrc_actuator per joint (7),
        for j in ARM_JOINTS:  # then the pusher site's position (3) and velocity (3)
            spec.add_sensor(name=f"act_{j}", type=mujoco.mjtSensor.mjSENS_JOINTACTFRC,
                            objtype=mujoco.mjtObj.mjOBJ_JOINT, objname=j)
        for name, kind in (("x", mujoco.mjtSensor.mjSENS_FRAMEPOS), ("xd", mujoco.mjtSensor.mjSENS_FRAMELINVEL)):
            spec.add_sensor(name=f"pusher_{name}", type=kind, objtype=mujoco.mjtObj.mjOBJ_SITE,
                            objname="pusher")


def impedance_controls(x_d: jax.Array, k: jax.Array, kappa_v: jax.Array, xp=jnp) -> jax.Array:
    """ctrl (15,) of the "actuators" controller: x_d (3,) m, k (3, 3) N/m, kappa_v () N s/m.

    xp: jnp (traced) or np (native float64).
    """
    dtype = xp.result_type(x_d, k)
    return xp.concatenate([k @ x_d, xp.broadcast_to(-kappa_v, (3,)).astype(dtype),  # Eq. (11)
                           stiffness_controls(k, xp), xp.zeros(3, dtype)])


def mj_model(config: ArmConfig = ArmConfig(), path: Path | str | None = None,
             sensors: bool = False) -> mujoco.MjModel:
    """Loads the scene, applies `config` and stores the IK start configuration as keyframe "start".

    With `config.controller == "actuators"` the model carries the impedance actuators (and,
    with `sensors`, one joint-actuator-force sensor per arm joint for the native backend).

    Raises:
      FileNotFoundError: the MJCF file is missing.
      ValueError: a config field is out of range, or x_start / x_goal is unreachable.
    """
    config.validate()
    path = Path(path) if path is not None else asset_path()
    if not path.is_file():
        raise FileNotFoundError(f"arm scene asset not found: {path}")
    spec = mujoco.MjSpec.from_file(str(path))
    x_start, x_goal = np.asarray(config.x_start, float), np.asarray(config.x_goal, float)
    sc = config.scene_spec
    if config.with_box:
        box_pos = scenes.box_start(sc, x_start, x_goal, config.box_z)
    else:
        box_pos = np.array([*BOX_ASIDE_XY, config.box_z])
    scenes.apply(spec, sc, box_pos, sc.box_mass, sc.box_friction, x_start, x_goal)
    if not config.with_box:  # the pusher touches nothing (neither box nor fences)
        for g in ("pusher", "pusher_b"):
            spec.geom(g).contype = 0
    if config.controller == "actuators":
        _add_impedance_actuators(spec, config, sensors)
    scenes.set_options(spec, config)
    m = spec.compile()  # derived constants (invweight0, subtreemass) follow the masses set above
    ix = arm_indices(m)
    # qpos0 is the hinges' kinematic reference (the DH zero), so the start goes into the
    # keyframe "start" (load it with mj_resetDataKeyframe(m, d, m.key("start").id)).
    key = m.key("start").id
    m.key_qpos[key] = m.qpos0
    m.key_qpos[key, ix.qadr] = _reach_check(m, config)
    m.key_qvel[key] = 0.0
    return m


def native_control(m: mujoco.MjModel, d: mujoco.MjData, x_d, k, kappa_v, config: ArmConfig,
                   ix: ArmIndices | None = None) -> np.ndarray:
    """The impedance law in NumPy for native MuJoCo: (7,) joint torques incl. qfrc_bias.

    Call after `mj_step1` (kinematics and bias at the current state), set
    `qfrc_applied[dadr]`, then `mj_step2`.
    """
    ix = ix or arm_indices(m)
    jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    mujoco.mj_jacSite(m, d, jp, jr, ix.site)
    jp, jr = jp[:, ix.dadr], jr[:, ix.dadr]
    qd = d.qvel[ix.dadr]
    x, r = d.site_xpos[ix.site], d.site_xmat[ix.site].reshape(3, 3)
    f = np.asarray(k) @ (np.asarray(x_d) - x) - kappa_v * (jp @ qd)  # Eq. (11)
    mom = config.k_rot * _rot_error(r, R_DES) - config.d_rot * (jr @ qd)
    jac = np.vstack([jp, jr])
    jjt = jac @ jac.T + config.pinv_damping**2 * np.eye(6)
    null = np.eye(N_ARM) - jac.T @ np.linalg.solve(jjt, jac)
    return jp.T @ f + jr.T @ mom + null @ (-config.d_null * qd) + d.qfrc_bias[ix.dadr]


def native_limit_torque(m: mujoco.MjModel, d: mujoco.MjData) -> np.ndarray:
    """(nv,) part of qfrc_constraint due to joint limits (native, dense efc_J)."""
    nefc = d.nefc
    if nefc == 0:
        return np.zeros(m.nv)
    lim = d.efc_type[:nefc] == mujoco.mjtConstraint.mjCNSTR_LIMIT_JOINT
    jac = d.efc_J[: nefc * m.nv].reshape(nefc, m.nv)
    return jac.T @ (d.efc_force[:nefc] * lim)


def native_data(m: mujoco.MjModel) -> mujoco.MjData:
    """Native MjData at the keyframe "start" (box at rest, pusher at x_start)."""
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("start").id)
    mujoco.mj_forward(m, d)
    return d


def native_step(m: mujoco.MjModel, d: mujoco.MjData, x_d, k, kappa_v, config: ArmConfig,
                ix: ArmIndices | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One control step of `make_env`'s step in native MuJoCo (float64), in place on `d`.

    Returns:
      (f_ext (3,) N, tau_ext (7,) N m estimate, tau_ext_true (7,) N m), as in `ArmState`.
    """
    ix = ix or arm_indices(m)
    n = config.n_substeps
    actuators = config.controller == "actuators"
    if actuators:
        d.ctrl[:] = impedance_controls(np.asarray(x_d, float), np.asarray(k, float),
                                       np.asarray(kappa_v, float), xp=np)
    qd0 = d.qvel.copy()
    f_sum, task_sum, true_sum = np.zeros(3), np.zeros(N_ARM), np.zeros(N_ARM)
    jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    for _ in range(n):
        if actuators:
            mujoco.mj_step(m, d)
            task_sum += d.qfrc_actuator[ix.dadr]
        else:
            mujoco.mj_step1(m, d)
            tau = native_control(m, d, x_d, k, kappa_v, config, ix)
            d.qfrc_applied[ix.dadr] = tau
            mujoco.mj_step2(m, d)
            task_sum += tau - d.qfrc_bias[ix.dadr]
        # mj_step2 integrated qpos but the kinematics, Jacobian and efc are still those
        # of the positions the contact forces acted at
        tau_c = (d.qfrc_constraint - native_limit_torque(m, d))[ix.dadr]
        mujoco.mj_jacSite(m, d, jp, jr, ix.site)
        jac = np.vstack([jp[:, ix.dadr], jr[:, ix.dadr]])
        f_sum += np.linalg.solve(jac @ jac.T + 1e-9 * np.eye(6), jac @ tau_c)[:3]
        true_sum += tau_c
    qdd = (d.qvel - qd0) / config.dt
    mq = np.zeros(m.nv)
    mujoco.mj_mulM(m, d, mq, qdd)
    tau_hat = mq[ix.dadr] - task_sum / n
    if actuators:  # the model torques c + g - passive of the last substep's start state
        tau_hat += (d.qfrc_bias - d.qfrc_passive)[ix.dadr]
    return f_sum / n, tau_hat, true_sum / n


def native_observe(m: mujoco.MjModel, d: mujoco.MjData, ix: ArmIndices | None = None):
    """(x (3,), xd (3,)) of the pusher point at the current qpos/qvel (native)."""
    ix = ix or arm_indices(m)
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    jp = np.zeros((3, m.nv))
    mujoco.mj_jacSite(m, d, jp, None, ix.site)
    return d.site_xpos[ix.site].copy(), jp @ d.qvel


def make_env(config: ArmConfig = ArmConfig()) -> Env:
    """Builds the MJX arm pushing task as a `saphari_jax.rollout.Env` (m = 3).

    `observe` returns an `ArmObs` (an `Obs` with `tau_ext` added). `step(state, action)`
    uses `action.x_d`, `action.k` and `action.kappa_v` and ignores `action.command`.

    Raises:
      ValueError: a config field is out of range, the precision does not match
        jax_enable_x64, or x_start / x_goal is outside the workspace.
    """
    config.validate()
    x64 = jax.dtypes.canonicalize_dtype(jnp.float64) == jnp.float64
    if (config.precision == "float64") != x64:
        raise ValueError(
            f"ArmConfig.precision = {config.precision!r} but jax_enable_x64 = {x64}; "
            "call saphari_jax.envs.arm.enable_precision(config) before make_env"
        )
    m = mj_model(config)
    ix = arm_indices(m)
    # local device: under jax.distributed, jax.devices()[0] belongs to process 0 only
    dev = jax.local_devices()[0]
    mx = mjx.put_model(m, device=dev)
    data0 = mjx.make_data(mx, device=dev)
    dtype = data0.qpos.dtype
    qpos_start = np.asarray(m.key_qpos[m.key("start").id])  # (nq,) box pose + IK joint angles
    n_sub = config.n_substeps
    dadr = jnp.asarray(ix.dadr)
    site, body = ix.site, ix.body
    obj = int(m.jnt_qposadr[m.joint("box").id])  # box centre: qpos[obj:obj + 3]
    r_des = jnp.asarray(R_DES, dtype)
    k_rot, d_rot, d_null = (jnp.asarray(v, dtype) for v in (config.k_rot, config.d_rot, config.d_null))
    lam2 = jnp.asarray(config.pinv_damping**2, dtype)
    dt = jnp.asarray(config.dt, dtype)
    limit_type = int(mujoco.mjtConstraint.mjCNSTR_LIMIT_JOINT)
    zeros3, zeros7 = jnp.zeros(3, dtype), jnp.zeros(N_ARM, dtype)
    state0 = ArmState(data=data0, f_ext=zeros3, tau_ext=zeros7, tau_ext_true=zeros7)

    def jacobian(d):
        jp, jr = mjx.jac(mx, d, d.site_xpos[site], body)  # (nv, 3) each
        return jnp.concatenate([jp[dadr].T, jr[dadr].T])  # (6, 7)

    def reset(key: jax.Array) -> ArmState:
        del key  # deterministic start
        # inside the trace: a replace outside jit would trigger a second compile
        return state0._replace(data=state0.data.replace(qpos=jnp.asarray(qpos_start, dtype)))

    def observe(state: ArmState) -> ArmObs:
        # site_xpos / cdof are those of the last step1, one substep old: recompute the
        # kinematics of the current qpos (cheap next to a physics step).
        d = mjx.kinematics(mx, state.data)
        d = mjx.com_pos(mx, d)
        jac = jacobian(d)
        return ArmObs(
            x=d.site_xpos[site],
            xd=jac[:3] @ d.qvel[dadr],
            xdd=zeros3,
            f_ext=state.f_ext,
            x_obj=d.qpos[obj:obj + 3],
            tau_ext=state.tau_ext,
            tau_ext_true=state.tau_ext_true,
        )

    def contact_wrench(d, jac=None):
        """(tau_c (7,) contact torques on the arm, (6,) least-squares wrench) of the last step.

        jac: the (6, 7) Jacobian at d's kinematics, if the caller has it already.
        """
        impl = d._impl
        lim = (impl.efc_type == limit_type).astype(dtype)
        tau_c = (d.qfrc_constraint - impl.efc_J.T @ (impl.efc_force * lim))[dadr]
        jac = jacobian(d) if jac is None else jac
        return tau_c, jnp.linalg.solve(jac @ jac.T + 1e-9 * jnp.eye(6, dtype=dtype), jac @ tau_c)

    def run_substeps(substep, carry):
        """The n_substeps physics steps of one control step: scanned, or unrolled in Python."""
        if config.unroll_substeps:
            for _ in range(n_sub):
                carry, _ = substep(carry, None)
            return carry
        return jax.lax.scan(substep, carry, None, length=n_sub)[0]

    def step_actuators(state: ArmState, action: Action) -> ArmState:
        ctrl = impedance_controls(jnp.asarray(action.x_d, dtype), jnp.asarray(action.k, dtype),
                                  jnp.asarray(action.kappa_v, dtype))

        def substep(carry, _):
            d, f_sum, act_sum, true_sum = carry
            d = mjx.step(mx, d)  # kinematics and efc stay those of the pre-step state
            tau_c, wrench = contact_wrench(d)
            return (d, f_sum + wrench[:3], act_sum + d.qfrc_actuator[dadr], true_sum + tau_c), None

        qd0 = state.data.qvel
        d, f_sum, act_sum, true_sum = run_substeps(substep, (state.data.replace(ctrl=ctrl), zeros3, zeros7, zeros7))
        qdd = (d.qvel - qd0) / dt
        # M, bias and passive of the last substep's start state (as the native backend)
        model = mjx.mul_m(mx, d, qdd) + d.qfrc_bias - d.qfrc_passive
        tau_hat = model[dadr] - act_sum / n_sub
        return ArmState(data=d, f_ext=f_sum / n_sub, tau_ext=tau_hat, tau_ext_true=true_sum / n_sub)

    def step(state: ArmState, action: Action) -> ArmState:
        x_d = jnp.asarray(action.x_d, dtype)
        k = jnp.asarray(action.k, dtype)
        kappa_v = jnp.asarray(action.kappa_v, dtype)

        def substep(carry, _):
            d, f_sum, task_sum, true_sum = carry
            d = mjx_forward.fwd_position(mx, d)  # step1: kinematics, M, contacts
            d = mjx_forward.fwd_velocity(mx, d)  # step1: qfrc_bias
            jac = jacobian(d)
            qd = d.qvel[dadr]
            x, r = d.site_xpos[site], d.site_xmat[site]
            f = k @ (x_d - x) - kappa_v * (jac[:3] @ qd)  # Eq. (11)
            mom = k_rot * _rot_error(r, r_des, jnp) - d_rot * (jac[3:] @ qd)
            jjt = jac @ jac.T + lam2 * jnp.eye(6, dtype=dtype)
            null = jnp.eye(N_ARM, dtype=dtype) - jac.T @ jnp.linalg.solve(jjt, jac)
            tau_task = jac.T @ jnp.concatenate([f, mom]) + null @ (-d_null * qd)
            tau = tau_task + d.qfrc_bias[dadr]  # + gravity and Coriolis compensation
            d = d.replace(qfrc_applied=d.qfrc_applied.at[dadr].set(tau))
            d = mjx_forward.fwd_actuation(mx, d)  # step2
            d = mjx_forward.fwd_acceleration(mx, d)
            d = mjx_solver.solve(mx, d)
            tau_c, wrench = contact_wrench(d, jac)  # contact torques on the arm (same kinematics)
            d = mjx.euler(mx, d)
            return (d, f_sum + wrench[:3], task_sum + tau_task, true_sum + tau_c), None

        qd0 = state.data.qvel
        d, f_sum, task_sum, true_sum = run_substeps(substep, (state.data, zeros3, zeros7, zeros7))
        # M qdd + bias - measured torque = M qdd - mean(tau - bias), qdd by finite difference
        qdd = (d.qvel - qd0) / dt
        tau_hat = mjx.mul_m(mx, d, qdd)[dadr] - task_sum / n_sub
        return ArmState(data=d, f_ext=f_sum / n_sub, tau_ext=tau_hat, tau_ext_true=true_sum / n_sub)

    return Env(
        name="arm_pushing",
        m=3,
        dt=config.dt,
        n_steps=config.n_steps,
        reset=reset,
        observe=observe,
        step=step_actuators if config.controller == "actuators" else step,
        bound=config.bound,
    )


def arm_ext_torque(state: ArmState) -> jax.Array:
    """(7,) N m, the estimated external joint torques T_ext of the last control step."""
    return state.tau_ext
