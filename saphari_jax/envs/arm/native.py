"""Native CPU backend for the 7-DoF arm: its "actuators" controller stepped by `mujoco.rollout`.

The arm's Cartesian impedance with `ArmConfig.controller = "actuators"` is run by MuJoCo's
own actuators (site transmissions, gravcomp, joint damping; `envs.arm.model`), so a CDMP's
open-loop schedule x_d(t), K(t), kappa_v(t) becomes 15 controls per control step, held over
the substeps, exactly as the MJX env holds them. `mujoco.rollout` steps the rollouts over
threads and records, per physics step, the state and one joint-actuator-force sensor per
arm joint. The per-control-step observations follow from the recorded states, with the
same definitions as the MJX env:

* x, xd: the pusher site's position and velocity at the end of each control period;
* tau_ext (T_ext of eq. 22): M(s) (qdot_{i+1} - qdot_i) / dt + (qfrc_bias - qfrc_passive)(s)
  - mean_k qfrc_actuator_k, with s the state the last substep of the period started from;
* f_ext: the Cartesian force estimated from tau_ext as a real arm does, the least-squares
  wrench w with J(s)^T w = tau_ext (the MJX env reports the simulated contact force
  instead; the two agree to the estimate's error, tests/test_native_arm.py);
* x_obj: the box centre at the end of each control period;
* tau_ext_true: not available here (MuJoCo's constraint forces are not recorded); None.

The model terms at s (M, bias - passive, J) and at the final state (x, xd) come from one
MuJoCo evaluation per state, all B (N + 1) of them run in C by `mujoco.batch.Batch`
(`forward` to the velocity stage) in chunks of `CHUNK` states, each chunk followed by NumPy
over its arrays, the chunks spread over `nthread` threads: no Python runs per step. The
evaluation uses a lean copy of the arm (`pass_model`): no actuators, contacts, constraints
or sensors, and gravity off. On the arm's dofs gravity and the gravcomp of every arm link
cancel (qfrc_bias holds g, qfrc_passive the same g), so bias - passive there is the
Coriolis/centrifugal torque plus the joint damping either way; `pass_model` checks this,
M and J against the simulated model. Against one MuJoCo evaluation per step from Python
the results differ by rounding only (measured 3.1e-14 N m in tau_ext and 6e-14 N in f_ext
on 96 pushing rollouts of 10 s).

How, measured on the 2-core VM under a shared load, for 32 rollouts of 10 s (32 000
control steps; their rollout takes 1.4-2.7 s on 2 threads):

* one MuJoCo evaluation per step from Python: 0.51-0.93 s;
* sensors recorded by `mujoco.rollout`: MuJoCo 4.0.1 has none giving qfrc_bias,
  qfrc_passive, M a or a Jacobian (JOINTACTFRC is the actuator torque only): not possible;
* the same functions in JAX through the public `mujoco.mjx` API (float64, vmapped over all
  states, jitted once): 50-72 s after a 78 s compile, about 2 ms per state on this CPU;
* `mujoco.batch.Batch` on the simulated model with contacts, constraints and sensors
  off: 0.17 s in C plus 0.06 s NumPy; on `pass_model` (no transmissions of the 15 site
  actuators, no gravcomp): 0.11 s plus 0.06 s, the one used (0.15-0.24 s in all).

At batch 96 (benchmarks/bench_arm_native.py, 10 s rollouts) the pass takes 0.31-0.52 s
against 1.56 s for the per-step loop, 4-6 % of the arm's rollout, which stays the limit:
the arm's physics step costs about 1.35x the floating pusher's (15 site transmissions,
gravcomp on 7 links, 13 dofs), so its rollout alone runs at 0.73-0.74x the pusher's and
the whole native rollout at 0.71x (0.56x with the per-step loop).
"""

from __future__ import annotations

import dataclasses
import os
from concurrent.futures import ThreadPoolExecutor
from typing import Optional

import jax
import mujoco
import numpy as np
from mujoco import batch as mj_batch
from mujoco import rollout as mj_rollout

from saphari_jax.engine.choice import cpu_threads
from saphari_jax.envs.arm.config import N_ARM, ArmConfig, ArmIndices, arm_indices
from saphari_jax.envs.arm.env import ArmObs
from saphari_jax.envs.arm.model import impedance_controls, mj_model, native_data
from saphari_jax.envs.scene import box_centres
from saphari_jax.types import NativeBackendError

_STATE = mujoco.mjtState.mjSTATE_FULLPHYSICS  # time, qpos, qvel (act, plugin: empty here)
_DSBL = mujoco.mjtDisableBit
_PASS_OFF = _DSBL.mjDSBL_CONTACT | _DSBL.mjDSBL_CONSTRAINT | _DSBL.mjDSBL_SENSOR | _DSBL.mjDSBL_GRAVITY
CHUNK = 2048  # states per `mujoco.batch` call of the observation pass
CHECK_TOL = 1e-9  # relative: pass_model's M, bias - passive and J against the simulated model's


def pass_model(config: ArmConfig, m: mujoco.MjModel, ix: ArmIndices) -> mujoco.MjModel:
    """The model of the observation pass: `m`'s bodies and dofs without actuators, contacts,
    constraints, sensors and gravity (module docstring), `m`'s joint damping.

    Raises:
      RuntimeError: its M, bias - passive or site Jacobian on the arm's dofs differ from `m`'s
        at random states (e.g. an arm body without full gravcomp).
    """
    p = mj_model(dataclasses.replace(config, controller="projected"))
    if (p.nq, p.nv, p.nbody) != (m.nq, m.nv, m.nbody) or not np.array_equal(p.M_colind, m.M_colind):
        raise RuntimeError("pass_model: the arm without actuators has another tree than the simulated one")
    p.dof_damping[:], p.dof_dampingpoly[:] = m.dof_damping, m.dof_dampingpoly
    p.opt.disableflags |= int(_PASS_OFF)
    rng = np.random.default_rng(0)
    dm, dp = native_data(m), mujoco.MjData(p)
    site_p = p.site("pusher").id
    for _ in range(3):
        dm.qpos[ix.qadr] += 0.3 * rng.standard_normal(N_ARM)
        dm.qvel[:] = rng.standard_normal(m.nv)
        dp.qpos[:], dp.qvel[:] = dm.qpos, dm.qvel
        terms = []
        for mm, dd in ((m, dm), (p, dp)):
            mujoco.mj_forward(mm, dd)
            full = np.zeros((mm.nv, mm.nv))
            mujoco.mj_fullM(mm, dd, full)
            terms.append((full[np.ix_(ix.dadr, ix.dadr)], (dd.qfrc_bias - dd.qfrc_passive)[ix.dadr]))
        jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        mujoco.mj_jacSite(m, dm, jp, jr, ix.site)
        jac = _site_jacobian(p, ix, dp.site_xpos[None, site_p], dp.xaxis[None], dp.xanchor[None])[0]
        for name, a, b in (("M", terms[1][0], terms[0][0]), ("bias - passive", terms[1][1], terms[0][1]),
                           ("J", jac, np.vstack([jp, jr])[:, ix.dadr])):
            if np.abs(a - b).max() > CHECK_TOL * max(1.0, np.abs(b).max()):
                raise RuntimeError(f"pass_model: {name} on the arm's dofs differs from the simulated model's")
    return p


def _site_jacobian(m: mujoco.MjModel, ix: ArmIndices, site_x, axis, anchor) -> np.ndarray:
    """(S, 6, 7) site Jacobian on the arm's hinges: rows [z_j x (x - a_j); z_j].

    site_x (S, 3) m; axis, anchor (S, njnt, 3): `xaxis`, `xanchor` of S states.
    """
    j = m.dof_jntid[ix.dadr]
    z = axis[:, j]  # (S, 7, 3)
    jp = np.cross(z, site_x[:, None] - anchor[:, j])
    return np.concatenate([np.swapaxes(jp, 1, 2), np.swapaxes(z, 1, 2)], axis=1)


class NativeArm:
    """The native arm simulator: model with actuators and sensors, one MjData per thread."""

    obs_type = ArmObs

    def __init__(self, config: ArmConfig, nthread: Optional[int] = None):
        self.config = config.validate()
        if config.controller != "actuators":
            raise NativeBackendError(
                f"ArmConfig.controller = {config.controller!r}: the native backend runs the arm's "
                "'actuators' controller only (the impedance law inside MuJoCo); pass "
                "ArmConfig(controller='actuators') or use the MJX backend")
        m = self.model = mj_model(config, sensors=True)
        self.ix = arm_indices(m)
        self.nthread = int(nthread or cpu_threads())  # the cores this process may run on (taskset, cgroups)
        self.datas = [mujoco.MjData(m) for _ in range(self.nthread)]
        d = native_data(m)
        self.state0 = np.empty(mujoco.mj_stateSize(m, _STATE))
        mujoco.mj_getState(m, d, self.state0, _STATE)
        self.x0 = np.array(d.site_xpos[self.ix.site])  # (3,) m, the pusher at the start
        self.n_sub, self.n_steps, self.dt = config.n_substeps, config.n_steps, config.dt
        self.nu = m.nu
        self.iq = 1 + np.arange(m.nq)  # state columns of qpos (time comes first)
        self.iv = 1 + m.nq + np.arange(m.nv)  # ... and qvel
        self.pass_model = pass_model(config, m, self.ix)
        # the arm block of M's CSR entries: (row, column) in 0..6 and the entry index
        rows = np.repeat(np.arange(m.nv), m.M_rownnz)
        loc = np.full(m.nv, -1)
        loc[self.ix.dadr] = np.arange(N_ARM)
        keep = (loc[rows] >= 0) & (loc[m.M_colind] >= 0)
        self._m_entries = (loc[rows][keep], loc[m.M_colind][keep], np.flatnonzero(keep))
        self._site = self.pass_model.site("pusher").id
        self._batches: list = []  # one per worker thread of the observation pass
        self._pool: Optional[ThreadPoolExecutor] = None
        self._buf: dict = {}

    @staticmethod
    def controls(x_d: jax.Array, k: jax.Array, kappa_v: jax.Array) -> jax.Array:
        """ctrl (15,) of one control step (traceable)."""
        return impedance_controls(x_d, k, kappa_v)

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

    def _rows(self, states: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """(B, R, C): columns `cols` of trajectory rows `rows` (row 0: the start; row j: after step j)."""
        out = states[:, np.maximum(rows - 1, 0)[:, None], cols]
        out[:, rows == 0] = self.state0[cols]
        return out

    def _worker_batches(self, nw: int) -> list:
        """nw single-thread `mujoco.batch.Batch`es of `pass_model` (CHUNK states each) and their bound fields."""
        while len(self._batches) < nw:
            bt = mj_batch.Batch(self.pass_model, CHUNK, 1)
            self._batches.append((bt, *(bt.bind(f) for f in ("qpos", "qvel", "M", "qfrc_bias", "qfrc_passive",
                                                               "site_xpos", "xaxis", "xanchor"))))
        return self._batches[:nw]

    def _chunk(self, batch: tuple, lo: int, inputs: tuple, outputs: tuple) -> None:
        """States lo .. lo + CHUNK of `inputs` (q, v, qdd, act) through one Batch into `outputs` (x, xd, tau, f)."""
        bt, bq, bv, bm, bias, passive, sx, axis, anchor = batch
        q, v, qdd, act = (a[lo:lo + CHUNK] for a in inputs)
        k, ix, (r, c, e) = q.shape[0], self.ix, self._m_entries
        bq[:k], bv[:k] = q, v
        bt.forward(None if k == CHUNK else np.arange(k), stage=mujoco.mjtStage.mjSTAGE_VEL)
        mk = np.zeros((k, N_ARM, N_ARM))
        mk[:, r, c] = bm[:k, e]
        mk[:, c, r] = bm[:k, e]
        site_x = sx[:k, self._site]
        jac = _site_jacobian(self.pass_model, ix, site_x, axis[:k], anchor[:k])
        tau = np.einsum("sij,sj->si", mk, qdd) + (bias[:k] - passive[:k])[:, ix.dadr] - act
        jjt = jac @ np.swapaxes(jac, -1, -2) + 1e-9 * np.eye(6)
        f = np.linalg.solve(jjt, jac @ tau[..., None])[:, :3, 0]  # least-squares wrench, force part
        xd = np.einsum("sij,sj->si", jac[:, :3], v[:, ix.dadr])
        for out, val in zip(outputs, (site_x, xd, tau, f)):
            out[lo:lo + k] = val

    def observe_states(self, q: np.ndarray, v: np.ndarray, qdd: np.ndarray, act: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Observations at S states from `pass_model`, in chunks over up to `nthread` threads.

        Args:
          q (S, nq), v (S, nv): the states; qdd (S, 7) rad/s^2 and act (S, 7) N m: the arm's
            accelerations and actuator torques to take the model torque with.

        Returns:
          x (S, 3) m and xd (S, 3) m/s of the pusher site; tau = M qdd + qfrc_bias
          - qfrc_passive - act (S, 7) N m on the arm's dofs; f (S, 3) N, the force part of
          the least-squares wrench w with J^T w = tau.
        """
        s = q.shape[0]
        outputs = (np.empty((s, 3)), np.empty((s, 3)), np.empty((s, N_ARM)), np.empty((s, 3)))
        starts = list(range(0, s, CHUNK))
        nw = max(1, min(self.nthread, len(starts)))
        batches = self._worker_batches(nw)

        def work(w):
            for lo in starts[w::nw]:
                self._chunk(batches[w], lo, (q, v, qdd, act), outputs)

        if nw == 1:
            work(0)
        else:
            if self._pool is None:
                self._pool = ThreadPoolExecutor(max_workers=self.nthread)
            list(self._pool.map(work, range(nw)))
        return outputs

    def observations(self, states: np.ndarray, sens: np.ndarray, sched=None) -> dict:
        """Per control step, float64: x, xd (B, N+1, 3), f_ext, x_obj (B, N, 3), tau_ext (B, N, 7).

        x and xd come from the site sensors (row m holds the sensors of the state after
        physics step m) and, at the final state, from `observe_states`, which gives tau_ext
        and f_ext at every s.
        """
        b, ns, _ = states.shape
        n, n_sub, na, dadr = ns // self.n_sub, self.n_sub, N_ARM, self.ix.dadr
        x, xd = np.empty((b, n + 1, 3)), np.empty((b, n + 1, 3))
        x[:, :n], xd[:, :n] = sens[:, ::n_sub, na:na + 3], sens[:, ::n_sub, na + 3:na + 6]
        ends = n_sub * np.arange(n + 1)  # trajectory rows at the control steps
        v_arm = self._rows(states, ends, self.iv[dadr])  # (B, N+1, 7)
        qdd, act = np.zeros((b, n + 1, na)), np.zeros((b, n + 1, na))  # the final state: no period
        qdd[:, :n] = (v_arm[:, 1:] - v_arm[:, :-1]) / self.dt
        act[:, :n] = sens[..., :na].reshape(b, n, n_sub, na).mean(axis=2)  # mean qfrc_actuator
        at = np.append(ends[1:] - 1, ns)  # each s, then the final state
        flat = lambda a: a.reshape(b * (n + 1), -1)  # noqa: E731
        xs, xds, tau, f = (a.reshape(b, n + 1, -1) for a in self.observe_states(
            flat(self._rows(states, at, self.iq)), flat(self._rows(states, at, self.iv)), flat(qdd), flat(act)))
        x[:, n], xd[:, n] = xs[:, n], xds[:, n]
        return {"x": x, "xd": xd, "f_ext": f[:, :n], "tau_ext": tau[:, :n],
                "x_obj": box_centres(self.model, states, n_sub)}
