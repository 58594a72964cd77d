"""Native CPU backend for the 7-DoF arm: its "actuators" controller stepped by `mujoco.rollout`.

The arm's Cartesian impedance with `ArmConfig.controller = "actuators"` is run by MuJoCo's
own actuators (site transmissions, gravcomp, joint damping; `envs.arm.model`), so a CDMP's
open-loop schedule x_d(t), K(t), kappa_v(t) becomes 15 controls per control step, held over
the substeps, exactly as the MJX env holds them. `mujoco.rollout` steps the rollouts over
threads and records, per physics step, the state and one joint-actuator-force sensor per
arm joint. The per-control-step observations are then computed from the recorded states
in float64 NumPy, with the same definitions as the MJX env:

* x, xd: the pusher site's position and velocity at the end of each control period;
* tau_ext (T_ext of eq. 22): M(s) (qdot_{i+1} - qdot_i) / dt + (qfrc_bias - qfrc_passive)(s)
  - mean_k qfrc_actuator_k, with s the state the last substep of the period started from;
* f_ext: the Cartesian force estimated from tau_ext as a real arm does, the least-squares
  wrench w with J(s)^T w = tau_ext (the MJX env reports the simulated contact force
  instead; the two agree to the estimate's error, tests/test_native_arm.py);
* x_obj: the box centre at the end of each control period;
* tau_ext_true: not available here (MuJoCo's constraint forces are not recorded); None.
"""

from __future__ import annotations

import os
from typing import Optional

import jax
import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

from saphari_jax.envs import arm
from saphari_jax.envs.pushing import box_centres

_STATE = mujoco.mjtState.mjSTATE_FULLPHYSICS  # time, qpos, qvel (act, plugin: empty here)


class NativeArm:
    """The native arm simulator: model with actuators and sensors, one MjData per thread."""

    obs_type = arm.ArmObs

    def __init__(self, config: arm.ArmConfig, nthread: Optional[int] = None):
        self.config = config.validate()
        if config.controller != "actuators":
            raise ValueError(f"NativeArm: ArmConfig.controller = {config.controller!r}; the native "
                             "backend runs controller='actuators' only")
        m = self.model = arm.mj_model(config, sensors=True)
        self.ix = arm.arm_indices(m)
        self.nthread = int(nthread or os.cpu_count() or 1)
        self.datas = [mujoco.MjData(m) for _ in range(self.nthread)]
        d = arm.native_data(m)
        self.state0 = np.empty(mujoco.mj_stateSize(m, _STATE))
        mujoco.mj_getState(m, d, self.state0, _STATE)
        self.x0 = np.array(d.site_xpos[self.ix.site])  # (3,) m, the pusher at the start
        self.n_sub, self.n_steps, self.dt = config.n_substeps, config.n_steps, config.dt
        self.nu = m.nu
        self.iq = 1 + np.arange(m.nq)  # state columns of qpos (time comes first)
        self.iv = 1 + m.nq + np.arange(m.nv)  # ... and qvel
        self._post = mujoco.MjData(m)
        self._buf: dict = {}

    @staticmethod
    def controls(x_d: jax.Array, k: jax.Array, kappa_v: jax.Array) -> jax.Array:
        """ctrl (15,) of one control step (traceable)."""
        return arm.impedance_controls(x_d, k, kappa_v)

    def simulate(self, ctrl: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """ctrl (B, N, 15) -> states (B, N n_sub, nstate), sensordata (B, N n_sub, 13).

        Row j holds the state after physics step j + 1 and the sensors of step j + 1: the
        actuator torques it applied (7) and the pusher's x, xd (6) at the state it started from.
        """
        ctrl = np.asarray(ctrl, np.float64)
        b, n = ctrl.shape[:2]
        ns = n * self.n_sub
        if self._buf.get(b, (None,))[0] is None or self._buf[b][0].shape[1] != ns:
            self._buf[b] = (np.empty((b, ns, self.state0.size)), np.empty((b, ns, self.model.nsensordata)),
                            np.zeros((b, self.model.nv)), np.broadcast_to(self.state0, (b, self.state0.size)).copy())
        out, sens, warm, init = self._buf[b]
        mj_rollout.rollout(self.model, self.datas[: max(1, min(self.nthread, b))], init,
                           np.repeat(ctrl, self.n_sub, axis=1), initial_warmstart=warm, state=out,
                           sensordata=sens, persistent_pool=True)
        return out, sens

    def observations(self, states: np.ndarray, sens: np.ndarray, sched=None) -> dict:
        """Per control step, float64: x, xd (B, N+1, 3), f_ext, x_obj (B, N, 3), tau_ext (B, N, 7).

        x and xd come from the site sensors (row m holds the sensors of the state after
        physics step m); M, bias and passive from one evaluation per control step at s.
        """
        m, d, ix = self.model, self._post, self.ix
        b, ns, _ = states.shape
        n, n_sub = ns // self.n_sub, self.n_sub
        dadr, site, na = ix.dadr, ix.site, arm.N_ARM
        x, xd = np.empty((b, n + 1, 3)), np.empty((b, n + 1, 3))
        x[:, :n], xd[:, :n] = sens[:, ::n_sub, na:na + 3], sens[:, ::n_sub, na + 3:na + 6]
        act = sens[..., :na].reshape(b, n, n_sub, na).mean(axis=2)  # (B, N, 7) mean qfrc_actuator
        model_tau = np.empty((b, n, m.nv))  # M(s) qdd + bias(s) - passive(s)
        jac = np.empty((b, n, 6, na))
        jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        mq, bias = np.zeros(m.nv), np.zeros(m.nv)
        for r in range(b):
            full = np.concatenate([self.state0[None], states[r]])  # (ns + 1, nstate): row j after step j
            q_all, v_all = full[:, self.iq], full[:, self.iv]
            d.qpos[:], d.qvel[:] = q_all[-1], v_all[-1]  # the final state has no sensor row
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            mujoco.mj_jacSite(m, d, jp, None, site)
            x[r, n], xd[r, n] = d.site_xpos[site], jp @ d.qvel
            qdd = (v_all[n_sub::n_sub] - v_all[:-1:n_sub]) / self.dt  # (N, nv) over each period
            for i in range(n):
                s = (i + 1) * n_sub - 1  # the state the period's last substep started from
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
        f = np.linalg.solve(jjt, (jac @ tau[..., None]))[..., :3, 0]  # least-squares wrench, force part
        return {"x": x, "xd": xd, "f_ext": f, "tau_ext": tau, "x_obj": box_centres(m, states, n_sub)}
