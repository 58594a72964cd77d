"""MJX object pushing (SAPHARI D6.2.1 Sec. 2.4): a pusher drives a box along a table.

The end-effector is two spheres side by side along x1 (a flat, two-contact face) on three
world-aligned slide joints. Each control step (dt = 10 ms, 100 Hz) runs `n_substeps`
MJX physics steps (default 5 -> 2 ms, 500 Hz); the Cartesian impedance law

    F = K (x_d - x) - kappa_v xdot + m_pusher g e_3          # Eq. (11) + gravity comp.

is re-evaluated from the current state at every substep (as the robot's 1 kHz
impedance controller does) and applied as `qfrc_applied` on the three slide dofs.
Because the dofs are world-aligned translations with no limits, the constraint force
on them (`qfrc_constraint`) is exactly the total contact force acting ON the pusher in
world frame; `Obs.f_ext` is its mean over the substeps of the last control step
(pushing the box in +x2 gives f_ext[1] < 0).

Precision: MJX follows `jax_enable_x64`. The default is float64, which the caller must
enable (`enable_precision(config)` or `jax.config.update("jax_enable_x64", True)`)
before `make_env`; float32 works with x64 off. `make_env` refuses a mismatch.
"""


import dataclasses
import importlib.resources
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from saphari_jax._mjx import mjx

from saphari_jax.envs import scene as scenes
from saphari_jax.envs import variability
from saphari_jax.envs.scene import box_centre_map, box_centres, box_pose  # noqa: F401 (public names here too)
from saphari_jax.envs.pushing_config import STICK_SLIP, X_GOAL, X_START, PushingConfig  # noqa: F401 (public names here too)
from saphari_jax.types import Action, Env, Obs

ASSET = "pushing.xml"


class PushState(NamedTuple):
    """Physics state of one rollout."""

    data: mjx.Data  # MJX state (box free joint first, then the pusher's 3 slides)
    f_ext: jax.Array  # (3,) N, mean contact force on the pusher over the last control step


def asset_path() -> Path:
    """Path of the shipped MJCF scene."""
    return Path(str(importlib.resources.files("saphari_jax.envs") / "assets" / ASSET))


def enable_precision(config: PushingConfig) -> None:
    """Sets jax_enable_x64 to match `config.precision` (call before building the env)."""
    jax.config.update("jax_enable_x64", config.validate().precision == "float64")


def mj_spec(config: PushingConfig = PushingConfig(), path: Path | str | None = None) -> mujoco.MjSpec:
    """The scene as an `MjSpec` with `config` applied (scene, masses, friction, box joint, solver).

    Compile it (`spec.compile()`) after adding to it, e.g. the native backend's actuators.
    See `mj_model` for the box joints.
    """
    config.validate()
    path = Path(path) if path is not None else asset_path()
    if not path.is_file():
        raise FileNotFoundError(f"pushing scene asset not found: {path}")
    spec = mujoco.MjSpec.from_file(str(path))
    sc = config.scene_spec
    scenes.apply(spec, sc, scenes.box_start(sc, X_START, X_GOAL, config.box_z), sc.box_mass, sc.box_friction,
                 X_START, X_GOAL)
    for g in ("pusher", "pusher_b"):
        spec.geom(g).mass = config.pusher_mass / 2.0
    if config.box_joint == "upright":
        _upright_box(spec, sc.box_friction)
    if config.friction_drop > 0:
        _stick_slip_actuator(spec, config)
    variability.add_perturbation(spec, config, X_START, X_GOAL)  # after the stick-slip: scene actuators first
    scenes.set_options(spec, config)
    return spec


def _stick_slip_actuator(spec: mujoco.MjSpec, config: PushingConfig) -> None:
    """Adds the stick-slip force on the box along x2: +c v2 clipped to +-dF (`finish_model` sets c).

    The contact friction is the static one (mu); the actuator pushes along the box's sliding
    velocity with dF = friction_drop mu m g once |v2| > slip_speed, so the sliding friction is
    mu m g - dF: static above kinetic, the drop MuJoCo's single coefficient does not model.
    """
    joint = "box_x2" if config.box_joint == "upright" else "box"
    a = spec.add_actuator(name=STICK_SLIP, trntype=mujoco.mjtTrn.mjTRN_JOINT, target=joint)
    a.gear = [1, 0, 0, 0, 0, 0] if config.box_joint == "upright" else [0, 1, 0, 0, 0, 0]
    a.gaintype, a.biastype = mujoco.mjtGain.mjGAIN_FIXED, mujoco.mjtBias.mjBIAS_AFFINE
    a.gainprm = np.zeros(10)  # the control has no effect: the force is the bias alone
    df = config.friction_drop_force
    a.forcelimited = True
    a.forcerange = [-df, df]


def finish_model(m: mujoco.MjModel, config: PushingConfig) -> mujoco.MjModel:
    """Sets what the spec cannot carry into the compiled model: the stick-slip gain c = dF / slip_speed."""
    if config.friction_drop > 0:
        m.actuator_biasprm[m.actuator(STICK_SLIP).id, :3] = [0.0, 0.0, config.friction_drop_force / config.slip_speed]
    return m


def mj_model(config: PushingConfig = PushingConfig(), path: Path | str | None = None) -> mujoco.MjModel:
    """Loads the scene and applies `config` (masses, friction, timestep, solver, box joint).

    With `config.box_joint == "upright"` the box cannot tip: its free joint becomes three
    world-aligned slides and a yaw hinge ("box_x1", "box_x2", "box_x3", "box_yaw"), and it
    stands on the table through one contact, a small "box_foot" sphere at the centre of its
    bottom face, with torsional friction (condim 4) of mu * a / sqrt(2), the spin torque per
    newton of normal load of the free box's four corner contacts. The friction cone keeps its
    coupling of normal load and of sliding and spinning; what is lost is tipping and the
    pressure shifting towards the leading edge. It replaces the four box-table contacts and
    the plane-box collision, the costliest part of the scene on a GPU (README, "Upright
    box"); "free" is the default. The box starts at the free box's resting height
    (`PushingConfig.box_z`) and settles a fraction of a millimetre lower on its one contact.

    Args:
      config: the task config.
      path: MJCF file; defaults to the shipped `assets/pushing.xml`.
    """
    return finish_model(mj_spec(config, path).compile(), config)  # derived constants follow the masses


FOOT_RADIUS = 0.005  # m, the upright box's foot sphere


def _upright_box(spec: mujoco.MjSpec, friction: float) -> None:
    """Edits the scene for `box_joint="upright"` (see `mj_model`)."""
    body = spec.body("box")
    spec.delete(spec.joint("box"))
    slide, hinge = mujoco.mjtJoint.mjJNT_SLIDE, mujoco.mjtJoint.mjJNT_HINGE
    for name, typ, axis in (("box_x1", slide, [1, 0, 0]), ("box_x2", slide, [0, 1, 0]),
                            ("box_x3", slide, [0, 0, 1]), ("box_yaw", hinge, [0, 0, 1])):
        body.add_joint(name=name, type=typ, axis=axis)
    box = spec.geom("box")
    half = float(box.size[2])
    box.contype, box.conaffinity = 0, 6  # the pusher (contype 2) and fences (4), not the table
    # torsional friction on both sides (MuJoCo takes the larger): the free box's four corners
    torsion = friction * 2.0 * float(box.size[0]) / np.sqrt(2.0)
    body.add_geom(name="box_foot", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[FOOT_RADIUS, 0, 0],
                  pos=[0.0, 0.0, -half + FOOT_RADIUS], mass=0.0, contype=1, conaffinity=0, condim=4,
                  solref=box.solref, solimp=box.solimp, rgba=[0.2, 0.4, 0.8, 1.0],
                  friction=[friction, torsion, 0.0001])
    table = spec.geom("table")
    table.friction = [friction, torsion, table.friction[2]]


def pusher_indices(m: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray]:
    """(qpos indices, dof indices) of the pusher's x1, x2, x3 slides."""
    j = [m.joint(f"pusher_x{i}").id for i in (1, 2, 3)]
    return np.asarray(m.jnt_qposadr[j]), np.asarray(m.jnt_dofadr[j])


def make_env(config: PushingConfig = PushingConfig()) -> Env:
    """Builds the MJX pushing task as a `saphari_jax.engine.rollout.Env` (m = 3).

    `step(state, action)` uses `action.x_d`, `action.k` and `action.kappa_v` and ignores
    `action.command` (which it re-evaluates at every substep).

    Raises:
      TypeError: config is not a `PushingConfig`. ValueError: a field out of range, or the
        precision does not match jax_enable_x64.
    """
    if not isinstance(config, PushingConfig):
        raise TypeError(f"pushing.make_env: config of type {type(config).__name__}; expected a PushingConfig "
                        "(saphari_jax.envs.pushing.PushingConfig(...))")
    config.validate()
    x64 = jax.dtypes.canonicalize_dtype(jnp.float64) == jnp.float64  # honours jax.enable_x64()
    if (config.precision == "float64") != x64:
        raise ValueError(
            f"PushingConfig.precision = {config.precision!r} but jax_enable_x64 = {x64}; "
            "call saphari_jax.envs.pushing.enable_precision(config) before make_env"
        )
    m = mj_model(config)
    # local device: under jax.distributed, jax.devices()[0] belongs to process 0 only
    mx = mjx.put_model(m, device=jax.local_devices()[0])
    return make_env_from_model(config, m, mx)


def make_env_from_model(config: PushingConfig, m: mujoco.MjModel, mx) -> Env:
    """`make_env(config)` around the MJX model `mx` of `m` = `mj_model(config)` with other values.

    `mx` may be a traced slice of a batched model, so one compiled rollout sweeps box masses,
    frictions or solver parameters by `jax.vmap` over models, e.g.
    ``jax.vmap(lambda mx, p, k: rollout(make_env_from_model(cfg, m, mx), ...))(mxs, ps, ks)``.
    Sizes, the pusher's mass (its gravity compensation) and the body layout come from
    `config` and `m` and must not vary.
    """
    qadr, dadr = pusher_indices(m)
    x0 = jnp.asarray(m.body_pos[m.body("pusher").id])  # (3,) m, pusher position at qpos = 0
    gcomp = jnp.asarray([0.0, 0.0, config.pusher_mass * -m.opt.gravity[2]])  # (3,) N
    # make_data keeps scan-carry dtypes stable. No mjx.forward here: step computes it, observe
    # reads only qpos/qvel, and an eager (or separately jitted) forward costs 10-35 s.
    data0 = mjx.make_data(mx, device=None if isinstance(mx.qpos0, jax.core.Tracer) else jax.local_devices()[0])
    dtype = data0.qpos.dtype
    state0 = PushState(data=data0, f_ext=jnp.zeros(3, dtype))
    n_sub = config.n_substeps
    qadr, dadr = jnp.asarray(qadr), jnp.asarray(dadr)
    b_idx, b_off = (jnp.asarray(a) for a in box_centre_map(m))  # box centre from qpos

    def reset(key: jax.Array) -> PushState:
        del key  # deterministic start
        return state0

    def observe(state: PushState) -> Obs:
        d = state.data
        return Obs(
            x=x0 + d.qpos[qadr],
            xd=d.qvel[dadr],
            xdd=jnp.zeros(3, dtype),
            f_ext=state.f_ext,
            x_obj=b_off.astype(dtype) + d.qpos[b_idx],
        )

    def step(state: PushState, action: Action) -> PushState:
        x_d = jnp.asarray(action.x_d, dtype)
        k = jnp.asarray(action.k, dtype)
        kappa_v = jnp.asarray(action.kappa_v, dtype)

        def substep(carry, _):
            d, f_sum = carry
            x, xd = x0 + d.qpos[qadr], d.qvel[dadr]
            force = k @ (x_d - x) - kappa_v * xd + gcomp  # Eq. (11) + gravity compensation
            d = d.replace(qfrc_applied=d.qfrc_applied.at[dadr].set(force))
            d = mjx.step(mx, d)
            return (d, f_sum + d.qfrc_constraint[dadr]), None

        (d, f_sum), _ = jax.lax.scan(
            substep, (state.data, jnp.zeros(3, dtype)), None, length=n_sub
        )
        return PushState(data=d, f_ext=f_sum / n_sub)

    return Env(
        name="pushing",
        m=3,
        dt=config.dt,
        n_steps=config.n_steps,
        reset=reset,
        observe=observe,
        step=step,
        bound=config.bound,
        model=mx,
    )
