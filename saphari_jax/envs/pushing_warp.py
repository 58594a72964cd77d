"""The pushing task in MuJoCo Warp: the native simulator's model, stepped on a GPU (or Warp's CPU device).

`WarpPushing` runs `pushing_native.native_model` (the scene plus the 12 actuators that
realise the impedance law at every physics step) in `saphari_jax.engine.warp.WarpStepper`,
so a rollout is the same open-loop schedule as on the native backend. Its observations
follow the native simulator's definitions, read from per-control-step records on the
device:

* x, xd: the pusher's slides at the end of each control step (plus the start);
* f_ext: the mean over the substeps of qfrc_constraint on the pusher's dofs, the
  contact force on the pusher (the native simulator recovers the same quantity from
  velocity differences; with the Euler integrator and no joint damping on the slides
  the two are equal);
* x_obj: the box centre at the end of each control step.

Everything is float32 (MuJoCo Warp's precision) and stays on the device.
"""

from typing import Optional

import jax.numpy as jnp
import numpy as np

from saphari_jax.engine.warp import WarpStepper
from saphari_jax.envs import pushing, variability
from saphari_jax.envs.pushing_native import NativePushing
from saphari_jax.envs.scene import box_centre_map
from saphari_jax.types import Obs

# contacts and constraint rows per world: the box's four corners on the table, the sphere on the box,
# the box on the fence, with room to spare (three rows each, elliptic cones); `WarpStepper` doubles
# them if a world ever needs more
NCONMAX, NJMAX = 16, 64


class WarpPushing:
    """The pushing simulator in MuJoCo Warp; the interface of `NativePushing` (`controls`,
    `simulate`, `observations`, `obs_type`, `x0`, `nthread`, `n_steps`), on the device."""

    obs_type = Obs
    on_device = True  # simulate/observations take and return JAX arrays

    def __init__(self, config: pushing.PushingConfig = pushing.PushingConfig(), nthread: Optional[int] = None,
                 device: Optional[str] = None):
        self.native = NativePushing(config, nthread=1)  # the model, x0 and the controls
        self.config, self.model = self.native.config, self.native.model
        self.x0, self.n_steps, self.n_sub = self.native.x0, self.native.n_steps, self.native.n_sub
        self.nthread = 1
        self.stepper = WarpStepper(self.model, self.n_sub, NCONMAX, NJMAX, device=device)
        m = self.model
        self._qadr, self._dadr = pushing.pusher_indices(m)
        self._q0 = np.asarray(m.qpos0[self._qadr], np.float32)
        self._box_idx, self._box_offset = box_centre_map(m)

    def controls(self, x_d, k, kappa_v):
        """ctrl (nu,) of one control step (traceable): as `NativePushing.controls`."""
        return self.native.controls(x_d, k, kappa_v)

    def simulate(self, ctrl, draws=None):
        """ctrl (B, N, nu) -> (per-control-step `Records` as JAX arrays, None).

        `draws`: an `envs.variability.Draws` with a leading B, one scene per world: the drawn
        models' fields batched over the worlds, the shifted box starts and the perturbing
        force in its actuator's controls (as `NativePushing.simulate`).
        """
        if draws is None:
            return self.stepper.records(self.stepper.run(ctrl)), None
        ctrl, models, init = self.native._drawn(np.asarray(ctrl, np.float64), draws)
        fields = {f: np.stack([getattr(mi, f) for mi in models]) for f in variability.BATCHED_FIELDS
                  if getattr(self.model, f).size}
        qpos = init[:, 1:1 + self.model.nq]
        return self.stepper.records(self.stepper.run(ctrl, fields, qpos)), None

    def observations(self, rec, sens, sched, draws=None) -> dict:
        """Per control step: x, xd (B, N+1, 3), f_ext, x_obj (B, N, 3) (JAX, float32); f_ext is the contact
        force alone (qfrc_constraint), a perturbing force is not part of it."""
        b = rec.qpos.shape[0]
        q = rec.qpos[:, :, self._qadr]
        x = jnp.concatenate([jnp.broadcast_to(jnp.asarray(self._q0), (b, 1, 3)), q], axis=1) + self.x0
        v = rec.qvel[:, :, self._dadr]
        xd = jnp.concatenate([jnp.zeros((b, 1, 3), v.dtype), v], axis=1)
        x_obj = rec.qpos[:, :, self._box_idx] + jnp.asarray(self._box_offset, rec.qpos.dtype)
        return {"x": x, "xd": xd, "f_ext": rec.qfrc_constraint[:, :, self._dadr], "x_obj": x_obj}
