"""Native-MuJoCo twins of the arm env's parts that only the tests need (float64 NumPy).

`native_step` is `envs.arm.env`'s step with MuJoCo C: the "projected" law evaluated in
NumPy between `mj_step1` and `mj_step2`, or `mj_step` with the "actuators" controls, and
the same external-torque definitions. It is the oracle the MJX env and the native backend
are tested against, and the Python-loop baseline of `benchmarks.probe_arm`.
"""

import mujoco
import numpy as np

from saphari_jax.envs import arm
from saphari_jax.envs.pushing import box_centres


def native_observe(m: mujoco.MjModel, d: mujoco.MjData, ix: arm.ArmIndices | None = None):
    """(x (3,) m, xd (3,) m/s) of the pusher point at the current qpos/qvel, as the env's observe."""
    ix = ix or arm.arm_indices(m)
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    jp = np.zeros((3, m.nv))
    mujoco.mj_jacSite(m, d, jp, None, ix.site)
    return d.site_xpos[ix.site].copy(), jp @ d.qvel


def native_control(m: mujoco.MjModel, d: mujoco.MjData, x_d, k, kappa_v, config: arm.ArmConfig,
                   ix: arm.ArmIndices | None = None) -> np.ndarray:
    """The impedance law in NumPy for native MuJoCo: (7,) joint torques incl. qfrc_bias.

    Call after `mj_step1` (kinematics and bias at the current state), set
    `qfrc_applied[dadr]`, then `mj_step2`.
    """
    ix = ix or arm.arm_indices(m)
    jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    mujoco.mj_jacSite(m, d, jp, jr, ix.site)
    jp, jr = jp[:, ix.dadr], jr[:, ix.dadr]
    qd = d.qvel[ix.dadr]
    x, r = d.site_xpos[ix.site], d.site_xmat[ix.site].reshape(3, 3)
    f = np.asarray(k) @ (np.asarray(x_d) - x) - kappa_v * (jp @ qd)  # Eq. (11)
    mom = config.k_rot * arm.rot_error(r, arm.R_DES) - config.d_rot * (jr @ qd)
    jac = np.vstack([jp, jr])
    jjt = jac @ jac.T + config.pinv_damping**2 * np.eye(6)
    null = np.eye(arm.N_ARM) - jac.T @ np.linalg.solve(jjt, jac)
    return jp.T @ f + jr.T @ mom + null @ (-config.d_null * qd) + d.qfrc_bias[ix.dadr]


def native_limit_torque(m: mujoco.MjModel, d: mujoco.MjData) -> np.ndarray:
    """(nv,) part of qfrc_constraint due to joint limits (native, dense efc_J)."""
    nefc = d.nefc
    if nefc == 0:
        return np.zeros(m.nv)
    lim = d.efc_type[:nefc] == mujoco.mjtConstraint.mjCNSTR_LIMIT_JOINT
    jac = d.efc_J[: nefc * m.nv].reshape(nefc, m.nv)
    return jac.T @ (d.efc_force[:nefc] * lim)


def native_step(m: mujoco.MjModel, d: mujoco.MjData, x_d, k, kappa_v, config: arm.ArmConfig,
                ix: arm.ArmIndices | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One control step of `make_env`'s step in native MuJoCo (float64), in place on `d`.

    Returns:
      (f_ext (3,) N, tau_ext (7,) N m estimate, tau_ext_true (7,) N m), as in `ArmState`.
    """
    ix = ix or arm.arm_indices(m)
    n = config.n_substeps
    actuators = config.controller == "actuators"
    if actuators:
        d.ctrl[:] = arm.impedance_controls(np.asarray(x_d, float), np.asarray(k, float),
                                       np.asarray(kappa_v, float), xp=np)
    qd0 = d.qvel.copy()
    f_sum, task_sum, true_sum = np.zeros(3), np.zeros(arm.N_ARM), np.zeros(arm.N_ARM)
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


def native_observations_loop(sim, states: np.ndarray, sens: np.ndarray) -> dict:
    """`NativeArm.observations` as one MuJoCo evaluation per rollout and control step from Python.

    The reference of the vectorised pass: x, xd (B, N+1, 3), f_ext, x_obj (B, N, 3) and
    tau_ext (B, N, 7) from `sim.simulate`'s states and sensors, with M, qfrc_bias and
    qfrc_passive of the simulated model at s (the state the period's last substep started from).
    """
    m, ix = sim.model, sim.ix
    d = mujoco.MjData(m)
    b, ns, _ = states.shape
    n_sub = sim.n_sub
    n = ns // n_sub
    dadr, site, na = ix.dadr, ix.site, arm.N_ARM
    iq, iv = 1 + np.arange(m.nq), 1 + m.nq + np.arange(m.nv)  # state columns (time comes first)
    x, xd = np.empty((b, n + 1, 3)), np.empty((b, n + 1, 3))
    x[:, :n], xd[:, :n] = sens[:, ::n_sub, na:na + 3], sens[:, ::n_sub, na + 3:na + 6]
    act = sens[..., :na].reshape(b, n, n_sub, na).mean(axis=2)
    model_tau = np.empty((b, n, m.nv))
    jac = np.empty((b, n, 6, na))
    jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    mq, bias = np.zeros(m.nv), np.zeros(m.nv)
    for r in range(b):
        full = np.concatenate([sim.state0[None], states[r]])  # row j: the state after step j
        q_all, v_all = full[:, iq], full[:, iv]
        d.qpos[:], d.qvel[:] = q_all[-1], v_all[-1]
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_jacSite(m, d, jp, None, site)
        x[r, n], xd[r, n] = d.site_xpos[site], jp @ d.qvel
        qdd = (v_all[n_sub::n_sub] - v_all[:-1:n_sub]) / sim.dt
        for i in range(n):
            s = (i + 1) * n_sub - 1
            d.qpos[:], d.qvel[:] = q_all[s], v_all[s]
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            mujoco.mj_crb(m, d)
            mujoco.mj_comVel(m, d)
            mujoco.mj_passive(m, d)
            mujoco.mj_rne(m, d, 0, bias)
            mujoco.mj_mulM(m, d, mq, qdd[i])
            mujoco.mj_jacSite(m, d, jp, jr, site)
            model_tau[r, i] = mq + bias - d.qfrc_passive
            jac[r, i, :3], jac[r, i, 3:] = jp[:, dadr], jr[:, dadr]
    tau = model_tau[..., dadr] - act
    jjt = jac @ np.swapaxes(jac, -1, -2) + 1e-9 * np.eye(6)
    f = np.linalg.solve(jjt, (jac @ tau[..., None]))[..., :3, 0]
    return {"x": x, "xd": xd, "f_ext": f, "tau_ext": tau, "x_obj": box_centres(m, states, n_sub)}
