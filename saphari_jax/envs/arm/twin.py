"""The env's control step on native MuJoCo in float64 NumPy, physics step by physics step.

`native_step` is `envs.arm.env`'s step with MuJoCo C: the "projected" law evaluated in
NumPy between `mj_step1` and `mj_step2`, or `mj_step` with the "actuators" controls, and
the same external-torque definitions. It is the Python-loop baseline of
`benchmarks.probe_arm` and the oracle the MJX env is tested against.
"""

import mujoco
import numpy as np

from saphari_jax.envs.arm.config import N_ARM, R_DES, ArmConfig, ArmIndices, arm_indices
from saphari_jax.envs.arm.ik import rot_error
from saphari_jax.envs.arm.model import impedance_controls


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
    mom = config.k_rot * rot_error(r, R_DES) - config.d_rot * (jr @ qd)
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
