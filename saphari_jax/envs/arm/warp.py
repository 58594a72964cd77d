"""The 7-DoF arm in MuJoCo Warp: the native simulator's model (its impedance in MuJoCo's actuators) on a GPU.

`WarpArm` steps `NativeArm`'s model in `saphari_jax.engine.warp.WarpStepper` with the
records the arm's observations need (the sensors of each control step's first substep and
their mean, the state before its last substep, the state at its end), and takes the
observations exactly as `NativeArm.observations` defines them: the model terms (M, bias,
the site Jacobian) at those states come from the same MuJoCo C pass
(`NativeArm.observe_states`, over the host's threads). Physics is float32 (MuJoCo Warp);
the records are copied to the host for that pass.
"""

from typing import Optional

import numpy as np

from saphari_jax.engine.warp import WarpStepper
from saphari_jax.envs.arm.config import N_ARM, ArmConfig
from saphari_jax.envs.arm.env import ArmObs
from saphari_jax.envs.arm.native import NativeArm
from saphari_jax.envs.scene import box_centre_map

# contacts and constraint rows per world: the pusher on the box, the box on the table and the fence, and
# the arm's joint limits, with room to spare; `WarpStepper` doubles them if a world needs more
NCONMAX, NJMAX = 32, 128


class WarpArm:
    """The arm's simulator in MuJoCo Warp; the interface of `NativeArm`."""

    obs_type = ArmObs

    def __init__(self, config: ArmConfig, nthread: Optional[int] = None, device: Optional[str] = None):
        self.native = NativeArm(config, nthread)  # model with sensors, the C pass, controls
        self.config, self.model = self.native.config, self.native.model
        self.x0, self.n_steps, self.n_sub = self.native.x0, self.native.n_steps, self.native.n_sub
        self.dt, self.nthread = self.native.dt, self.native.nthread
        self.stepper = WarpStepper(self.model, self.n_sub, NCONMAX, NJMAX, device=device, sensors=True,
                                   keyframe=self.model.key("start").id)  # where `NativeArm` starts (`native_data`)
        self._box_idx, self._box_offset = box_centre_map(self.model)

    def controls(self, x_d, k, kappa_v):
        """ctrl (15,) of one control step (traceable): as `NativeArm.controls`."""
        return self.native.controls(x_d, k, kappa_v)

    def simulate(self, ctrl):
        """ctrl (B, N, 15) -> (per-control-step `Records` as float64 NumPy, None)."""
        rec = self.stepper.run(ctrl)
        return type(rec)(*(None if a is None else a.numpy().astype(np.float64) for a in rec)), None

    def observations(self, rec, sens=None, sched=None) -> dict:
        """Per control step, float64: x, xd (B, N+1, 3), f_ext, x_obj (B, N, 3), tau_ext (B, N, 7)."""
        b, n = rec.qpos.shape[:2]
        na, dadr, nat = N_ARM, self.native.ix.dadr, self.native
        x, xd = np.empty((b, n + 1, 3)), np.empty((b, n + 1, 3))
        x[:, :n], xd[:, :n] = rec.sensor_first[..., na:na + 3], rec.sensor_first[..., na + 3:na + 6]
        v0 = nat.state0[nat.iv][dadr]
        v_arm = np.concatenate([np.broadcast_to(v0, (b, 1, na)), rec.qvel[..., dadr]], axis=1)  # (B, N+1, 7)
        qdd, act = np.zeros((b, n + 1, na)), np.zeros((b, n + 1, na))  # the final state: no period
        qdd[:, :n] = (v_arm[:, 1:] - v_arm[:, :-1]) / self.dt
        act[:, :n] = rec.sensor_mean[..., :na]  # mean qfrc_actuator
        q = np.concatenate([rec.qpos_last, rec.qpos[:, -1:]], axis=1)  # each period's last substep, then the end
        v = np.concatenate([rec.qvel_last, rec.qvel[:, -1:]], axis=1)
        flat = lambda a: a.reshape(b * (n + 1), -1)  # noqa: E731
        xs, xds, tau, f = (a.reshape(b, n + 1, -1) for a in nat.observe_states(flat(q), flat(v), flat(qdd), flat(act)))
        x[:, n], xd[:, n] = xs[:, n], xds[:, n]
        return {"x": x, "xd": xd, "f_ext": f[:, :n], "tau_ext": tau[:, :n],
                "x_obj": self._box_offset + rec.qpos[..., self._box_idx]}
