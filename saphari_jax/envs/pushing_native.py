"""The native pushing simulator: the pushing scene with the impedance law in 12 MuJoCo actuators.

A CDMP's x_d(t) and K(t) are functions of time only (eqs. 12-13), so the impedance law
F = K(t) (x_d(t) - x) - kappa_v xd + m_pusher g e_3 (eq. 11 + gravity compensation) can
run inside native MuJoCo at every physics step, exactly as the MJX env re-evaluates it at
every substep. The native model (`native_model`) is the pushing scene with 12 actuators:

* 3 motors on the slides, ctrl = [K (x_d - x_0)]_i + m g e_3: the state-free part;
* 3 velocity-gain actuators on the slides (gain = qdot_i), ctrl = -kappa_v;
* 6 length-gain actuators (gain = -L_a) on fixed tendons L_a = u_a^T q with
  u_a in {e1, e2, e3, e1+e2, e1+e3, e2+e3}; ctrl = c_a with K = sum_a c_a u_a u_a^T, i.e.
  c_ij = K_ij off the diagonal and c_i = K_ii - sum_{j != i} K_ij. These six rank-one
  matrices span the symmetric 3x3 matrices, so -sum_a c_a u_a L_a = -K q exactly.

`f_ext` (the contact force on the pusher, averaged over the substeps, as in the MJX env)
is recovered from the trajectory: the pusher's dofs are world-aligned slides of mass m, so
qfrc_constraint_k = m (v_{k+1} - v_k) / h - [K (x_d - x_k) - kappa_v v_k] (Euler).
"""

from __future__ import annotations

import os
from typing import Optional

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

from saphari_jax.engine.choice import cpu_threads
from saphari_jax.envs import pushing, variability
from saphari_jax.envs._stiffness import DIRS, stiffness_controls
from saphari_jax.types import Obs

NU = 12  # actuators of the native model (module docstring)
_STATE = mujoco.mjtState.mjSTATE_FULLPHYSICS  # time, qpos, qvel (act, plugin: empty here)


def native_model(config: pushing.PushingConfig = pushing.PushingConfig()) -> mujoco.MjModel:
    """The pushing scene plus the 12 impedance actuators, with `config` applied by `pushing.mj_model`."""
    spec = pushing.mj_spec(config)
    joints = [f"pusher_x{i}" for i in (1, 2, 3)]
    for i, j in enumerate(joints):
        a = spec.add_actuator(name=f"ff_{i}", trntype=mujoco.mjtTrn.mjTRN_JOINT, target=j)
        a.gaintype, a.biastype = mujoco.mjtGain.mjGAIN_FIXED, mujoco.mjtBias.mjBIAS_NONE
        a.gainprm[:3] = [1.0, 0.0, 0.0]
    for i, j in enumerate(joints):
        a = spec.add_actuator(name=f"damp_{i}", trntype=mujoco.mjtTrn.mjTRN_JOINT, target=j)
        a.gaintype, a.biastype = mujoco.mjtGain.mjGAIN_AFFINE, mujoco.mjtBias.mjBIAS_NONE
        a.gainprm[:3] = [0.0, 0.0, 1.0]  # force = ctrl * qdot_i
    for n, d in enumerate(DIRS):
        t = spec.add_tendon(name=f"u_{n}")
        for i in d:
            t.wrap_joint(joints[i], 1.0)
        a = spec.add_actuator(name=f"stiff_{n}", trntype=mujoco.mjtTrn.mjTRN_TENDON, target=f"u_{n}")
        a.gaintype, a.biastype = mujoco.mjtGain.mjGAIN_AFFINE, mujoco.mjtBias.mjBIAS_NONE
        a.gainprm[:3] = [0.0, -1.0, 0.0]  # force = -ctrl * L_a
    m = pushing.finish_model(spec.compile(), config)
    if m.nu != NU + n_scene(config):
        raise RuntimeError(f"native_model: expected {NU + n_scene(config)} actuators, got {m.nu}")
    return m


def n_scene(config: pushing.PushingConfig) -> int:
    """Actuators of the scene itself (the stick-slip force, the perturbing force), before the 12 impedance
    ones; the stick-slip's control is 0, the perturbing force's is its force in N (`envs.variability`)."""
    return int(config.friction_drop > 0) + int(tuple(config.perturb_force) != (0.0, 0.0))


def impedance_controls(x_d, k, kappa_v, x0, gcomp) -> jax.Array:
    """ctrl (12,) of the native model for one control step: x_d (3,), k (3, 3), kappa_v ()."""
    ff = k @ (x_d - x0) + gcomp
    return jnp.concatenate([ff, jnp.broadcast_to(-kappa_v, (3,)), stiffness_controls(k)])


class NativePushing:
    """The native pushing simulator: model, one MjData per thread, `mujoco.rollout` stepping.

    Interface shared with `arm.NativeArm`: `controls`, `simulate`, `observations`,
    `obs_type`, `x0`, `nthread`, `n_steps`.
    """

    obs_type = Obs

    def __init__(self, config: pushing.PushingConfig = pushing.PushingConfig(),
                 nthread: Optional[int] = None):
        self.config = config.validate()
        self.model = native_model(config)
        self.nthread = int(nthread or cpu_threads())  # the cores this process may run on (taskset, cgroups)
        self.datas = [mujoco.MjData(self.model) for _ in range(self.nthread)]
        m = self.model
        qadr, dadr = pushing.pusher_indices(m)
        self.x0 = np.array(m.body_pos[m.body("pusher").id])  # (3,) m
        self.gcomp = np.array([0.0, 0.0, config.pusher_mass * -m.opt.gravity[2]])  # (3,) N
        self.n_sub = config.n_substeps
        self.n_steps = config.n_steps
        self.h = m.opt.timestep
        self.mass = float(config.pusher_mass)
        d = mujoco.MjData(m)
        self.state0 = np.empty(mujoco.mj_stateSize(m, _STATE))
        mujoco.mj_getState(m, d, self.state0, _STATE)
        self.iq = 1 + qadr  # state columns of the pusher's qpos (time comes first)
        self.iv = 1 + m.nq + dadr  # ... and qvel
        self._buf: dict = {}
        # the perturbing force's control column, and its direction where it acts on the pusher
        self.perturb_col = (m.actuator(variability.PERTURB).id
                            if tuple(config.perturb_force) != (0.0, 0.0) else None)
        self.perturb_dir = (variability.force_direction(config, pushing.X_START, pushing.X_GOAL)
                            if variability.perturbs_ee(config) else None)

    def controls(self, x_d: jax.Array, k: jax.Array, kappa_v: jax.Array) -> jax.Array:
        """ctrl (nu,) of one control step (traceable): the scene's actuators' zeros, then the 12 impedance ones."""
        dtype = jnp.result_type(x_d)
        ctrl = impedance_controls(x_d, k, kappa_v, jnp.asarray(self.x0, dtype), jnp.asarray(self.gcomp, dtype))
        return jnp.concatenate([jnp.zeros((n_scene(self.config),), dtype), ctrl])

    def simulate(self, ctrl: np.ndarray, draws=None) -> tuple[np.ndarray, None]:
        """Steps B rollouts: ctrl (B, N, nu) per control step -> (states (B, N * n_sub, nstate), None).

        Row j of the states is the full physics state after physics step j + 1 (no sensors).
        `draws`: an `envs.variability.Draws` with a leading B, one scene per rollout: a pool of
        drawn models (one per distinct friction and mass), shifted box starts and the
        perturbing force in its actuator's controls.
        """
        ctrl = np.asarray(ctrl, np.float64)
        b, n = ctrl.shape[:2]
        if b not in self._buf:
            self._buf[b] = (np.empty((b, n * self.n_sub, self.state0.size)),
                            np.zeros((b, self.model.nv)),
                            np.broadcast_to(self.state0, (b, self.state0.size)).copy())
        out, warm, init = self._buf[b]
        if out.shape[1] != n * self.n_sub:
            out = np.empty((b, n * self.n_sub, self.state0.size))
        model = self.model
        if draws is not None:
            ctrl, model, init = self._drawn(ctrl, draws)
        per_step = np.repeat(ctrl, self.n_sub, axis=1)
        mj_rollout.rollout(model, self.datas[: max(1, min(self.nthread, b))], init, per_step,
                           initial_warmstart=warm, state=out, persistent_pool=True)
        return out, None

    def _drawn(self, ctrl: np.ndarray, draws):
        """(ctrl with the perturbing force, one model per rollout, start states) of B drawn scenes."""
        fm = np.stack([np.asarray(draws.friction, np.float64), np.asarray(draws.mass, np.float64)], 1)
        uniq, inv = np.unique(fm, axis=0, return_inverse=True)
        pool = variability.drawn_models(self.model, self.config, uniq[:, 0], uniq[:, 1])
        models = [pool[i] for i in np.ravel(inv)]
        init = variability.start_states(self.model, self.state0, np.asarray(draws.shift, np.float64))
        if self.perturb_col is not None:
            ctrl = ctrl.copy()
            ctrl[:, :, self.perturb_col] = np.asarray(draws.force, np.float64)
        return ctrl, models, init

    def observations(self, states: np.ndarray, sens, sched, draws=None) -> dict:
        """Per control step, float64: x, xd (B, N+1, 3), f_ext, x_obj (B, N, 3) (box centre).

        f_ext is the contact force on the pusher: a perturbing force on it (`draws`) is not part of it.
        """
        x, xd, f_ext = self.trajectories(states, sched.x_d, sched.k, sched.kappa_v)
        if draws is not None and self.perturb_dir is not None:
            f_ext = f_ext - np.asarray(draws.force, np.float64)[..., None] * self.perturb_dir
        return {"x": x, "xd": xd, "f_ext": f_ext, "x_obj": pushing.box_centres(self.model, states, self.n_sub)}

    def trajectories(self, states: np.ndarray, sched_x_d, sched_k, sched_kv):
        """Per control step x (B, N+1, 3), xd (B, N+1, 3) and f_ext (B, N, 3) (float64 NumPy)."""
        b, ns, _ = states.shape
        n = ns // self.n_sub
        q = np.concatenate([np.broadcast_to(self.state0[self.iq], (b, 1, 3)), states[:, :, self.iq]], 1)
        v = np.concatenate([np.broadcast_to(self.state0[self.iv], (b, 1, 3)), states[:, :, self.iv]], 1)
        x = self.x0 + q  # (B, ns + 1, 3)
        xk = x[:, :-1].reshape(b, n, self.n_sub, 3)
        vk = v[:, :-1].reshape(b, n, self.n_sub, 3)
        x_d = np.asarray(sched_x_d, np.float64)
        k = np.asarray(sched_k, np.float64)
        kv = np.asarray(sched_kv, np.float64)
        force = (np.einsum("bnij,bnsj->bnsi", k, x_d[:, :, None] - xk)
                 - kv[:, :, None, None] * vk)  # F_k - gcomp at each physics step
        dv = (v[:, 1:] - v[:, :-1]).reshape(b, n, self.n_sub, 3)
        f_ext = np.mean(self.mass * dv / self.h - force, axis=2)  # mean qfrc_constraint, (B, N, 3)
        return x[:, :: self.n_sub], v[:, :: self.n_sub], f_ext
