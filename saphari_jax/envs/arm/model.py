"""The arm's MuJoCo model: the MJCF scene, its edits from `ArmConfig`, the "actuators" controller.

The scene (`assets/arm.xml`) is the pushing scene of `envs.pushing` (table top z = 0, a
0.1 m box, the paper's start and goal) with the floating pusher replaced by an arm whose
base stands at the origin (the paper's robot base frame) and whose flange carries the
same flat two-sphere pusher, pointing down. The controlled point x is the midpoint of the
two sphere centres (site "pusher").

`ArmConfig.controller = "actuators"` runs the Cartesian impedance of `envs.arm.env` inside
MuJoCo instead, so that MJX and native MuJoCo (`saphari_jax.native`, which needs it) step
the very same model with open-loop controls held over the control period:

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
"""

import importlib.resources
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from saphari_jax.envs import scene as scenes
from saphari_jax.envs._stiffness import DIRS, stiffness_controls
from saphari_jax.envs.arm.config import ARM_JOINTS, N_ARM, R_DES, ArmConfig, arm_indices
from saphari_jax.envs.arm.ik import reach_check

ASSET = "arm.xml"
BOX_ASIDE_XY = np.array([0.35, -0.6])  # m, where the box waits when with_box=False


def asset_path() -> Path:
    """Path of the shipped MJCF scene."""
    return Path(str(importlib.resources.files("saphari_jax.envs") / "assets" / ASSET))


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
    m.key_qpos[key, ix.qadr] = reach_check(m, config)
    m.key_qvel[key] = 0.0
    return m


def native_data(m: mujoco.MjModel) -> mujoco.MjData:
    """Native MjData at the keyframe "start" (box at rest, pusher at x_start)."""
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("start").id)
    mujoco.mj_forward(m, d)
    return d
