"""The MJX arm pushing env under Cartesian impedance control (`ArmConfig.controller`).

"projected" control, re-evaluated at every physics substep as the robot's 1 kHz
controller does:

    F   = K (x_d - x) - kappa_v xdot                           # Eq. (11)
    M   = k_rot e_R - d_rot omega                              # hold the tool orientation
    tau = J_p^T F + J_r^T M + (I - J^T J^+T)(-d_null qdot) + qfrc_bias
    J^+ = J^T (J J^T + lambda^2 I)^-1                          # damped pseudo-inverse, J (6, 7)

with e_R = 1/2 sum_i R[:, i] x R_des[:, i] (`ik.rot_error`) and qfrc_bias (gravity,
Coriolis, centrifugal) from the current state. Jacobians come from `mjx.jac`. Each
substep runs MuJoCo's step1/step2 split (position and velocity stages, then the
controller, then actuation, acceleration, constraint solve and Euler), so the control
law sees the kinematics of the state it acts on, exactly as `mj_step1`/`mj_step2` do.
"actuators" control steps the model's impedance actuators (`envs.arm.model`) with
`mjx.step`, the controls held over the control period.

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
"""

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from saphari_jax._mjx import mjx
from saphari_jax.envs.arm.config import N_ARM, R_DES, ArmConfig, arm_indices
from saphari_jax.envs.arm.ik import rot_error
from saphari_jax.envs.arm.model import impedance_controls, mj_model
from saphari_jax.types import Action, Env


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


def make_env(config: ArmConfig = ArmConfig()) -> Env:
    """Builds the MJX arm pushing task as a `saphari_jax.rollout.Env` (m = 3).

    `observe` returns an `ArmObs` (an `Obs` with `tau_ext` added). `step(state, action)`
    uses `action.x_d`, `action.k` and `action.kappa_v` and ignores `action.command`.

    Raises:
      TypeError: config is not an `ArmConfig`.
      ValueError: a config field is out of range, the precision does not match
        jax_enable_x64, or x_start / x_goal is outside the workspace.
    """
    if not isinstance(config, ArmConfig):
        raise TypeError(f"arm.make_env: config of type {type(config).__name__}; expected an ArmConfig "
                        "(saphari_jax.envs.arm.ArmConfig(...))")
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
            d = mjx.fwd_position(mx, d)  # step1: kinematics, M, contacts
            d = mjx.fwd_velocity(mx, d)  # step1: qfrc_bias
            jac = jacobian(d)
            qd = d.qvel[dadr]
            x, r = d.site_xpos[site], d.site_xmat[site]
            f = k @ (x_d - x) - kappa_v * (jac[:3] @ qd)  # Eq. (11)
            mom = k_rot * rot_error(r, r_des, jnp) - d_rot * (jac[3:] @ qd)
            jjt = jac @ jac.T + lam2 * jnp.eye(6, dtype=dtype)
            null = jnp.eye(N_ARM, dtype=dtype) - jac.T @ jnp.linalg.solve(jjt, jac)
            tau_task = jac.T @ jnp.concatenate([f, mom]) + null @ (-d_null * qd)
            tau = tau_task + d.qfrc_bias[dadr]  # + gravity and Coriolis compensation
            d = d.replace(qfrc_applied=d.qfrc_applied.at[dadr].set(tau))
            d = mjx.fwd_actuation(mx, d)  # step2
            d = mjx.fwd_acceleration(mx, d)
            d = mjx.solve(mx, d)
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
