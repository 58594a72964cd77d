"""MuJoCo Warp stepping of open-loop control schedules: B worlds, N control steps, one CUDA graph a step.

A CDMP's impedance schedule is a function of time only (eqs. 12-13), so the native
backend's models, whose actuators run the impedance law at every physics step, run in
MuJoCo Warp unchanged: the controls of all N control steps are copied to the device once,
and each control step is [set ctrl_i, n_sub x (mjw.step, add qfrc_constraint), record].
On a CUDA device that step is captured once as a graph and replayed N times (its control
index lives in a device counter, so one graph serves every step); on the CPU the same
kernels are launched directly. Per control step the stepper records, in float32:

* qpos (B, N, nq) and qvel (B, N, nv) at the end of the step;
* the mean over its substeps of qfrc_constraint (B, N, nv): the constraint (contact)
  forces on every dof, from which a task reads its external force;
* with `sensors`: the sensors of its first substep (the state the step started from) and
  their mean over its substeps (B, N, nsensordata each), and qpos, qvel at the start of its
  last substep (what a model-based torque estimate is taken at, as the native arm does).

The records stay on the device; `records` hands them to JAX (zero-copy on a GPU).
MuJoCo Warp computes in float32. Contact and constraint buffers are sized per world
(`nconmax`, `njmax`) from the task's own count, not MuJoCo Warp's generic default, so a
large batch holds no unused constraint rows.
"""


import contextlib
import io
from typing import NamedTuple

import numpy as np

WARP_PINS = {"mujoco-warp": "4.0.0", "warp-lang": "1.20.1"}  # measured to work with mujoco 4.0.1


class WarpUnavailable(RuntimeError):
    """MuJoCo Warp cannot run here (not installed, or no usable device)."""


def import_warp():
    """(warp, mujoco_warp), imported quietly; `WarpUnavailable` in one line if either is missing."""
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            import warp as wp
            import mujoco_warp as mjw
    except ImportError as e:
        pins = " ".join(f"{k}=={v}" for k, v in WARP_PINS.items())
        raise WarpUnavailable(f"MuJoCo Warp is not installed ({e.name} is missing); pip install "
                              f"'saphari-jax[warp]' (or {pins})") from None
    wp.config.quiet = True
    wp.config.log_level = wp.LOG_WARNING  # no line per compiled kernel module
    return wp, mjw


@contextlib.contextmanager
def _quiet_stderr():
    """Holds back what C code writes to stderr (Warp's "no CUDA driver" line on a machine without a GPU)."""
    import os
    import sys

    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 2)
            yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def warp_device() -> str:
    """"cuda:0" where a CUDA device is visible to Warp, else "cpu"."""
    wp, _ = import_warp()
    with contextlib.redirect_stdout(io.StringIO()), _quiet_stderr():
        wp.init()
    return "cuda:0" if wp.get_cuda_device_count() > 0 else "cpu"


class Records(NamedTuple):
    """Per-control-step records of B worlds (float32, on the stepper's device); the last four only with
    `WarpStepper(sensors=True)`, else None."""

    qpos: object  # (B, N, nq) at the end of each control step
    qvel: object  # (B, N, nv)
    qfrc_constraint: object  # (B, N, nv) mean over the step's substeps
    sensor_first: object = None  # (B, N, nsensordata) sensors of the step's first substep
    sensor_mean: object = None  # (B, N, nsensordata) their mean over the substeps
    qpos_last: object = None  # (B, N, nq) at the start of the step's last substep
    qvel_last: object = None  # (B, N, nv)


MAX_GROWTH = 4  # doublings of the contact buffers before a batch is given up

_KERNELS: dict = {}


def _kernels():
    """The stepper's own small kernels (defined once, on first use)."""
    if _KERNELS:
        return _KERNELS
    wp, _ = import_warp()

    @wp.kernel
    def set_ctrl(ctrl_all: wp.array3d(dtype=wp.float32), step: wp.array(dtype=wp.int32),
                 ctrl: wp.array2d(dtype=wp.float32)):
        w, j = wp.tid()
        ctrl[w, j] = ctrl_all[w, step[0], j]

    @wp.kernel
    def accumulate(src: wp.array2d(dtype=wp.float32), acc: wp.array2d(dtype=wp.float32)):
        w, j = wp.tid()
        acc[w, j] = acc[w, j] + src[w, j]

    @wp.kernel
    def record(src: wp.array2d(dtype=wp.float32), step: wp.array(dtype=wp.int32), scale: wp.float32,
               dst: wp.array3d(dtype=wp.float32)):
        w, j = wp.tid()
        dst[w, step[0], j] = scale * src[w, j]

    @wp.kernel
    def advance(step: wp.array(dtype=wp.int32)):
        step[0] = step[0] + 1

    _KERNELS.update(set_ctrl=set_ctrl, accumulate=accumulate, record=record, advance=advance)
    return _KERNELS


class WarpStepper:
    """Steps an `mujoco.MjModel` with open-loop per-control-step controls in MuJoCo Warp.

    Args:
      mjm: the model (its options: timestep, solver, iterations, cone, ...).
      n_sub: physics steps per control step.
      nconmax, njmax: contacts and constraint rows allocated per world.
      device: a Warp device ("cuda:0", "cpu"); default `warp_device()`.
      sensors: also record the sensors and the state before the last substep (`Records`).
      keyframe: start every run from this keyframe of `mjm` (default: the model's qpos0, at rest).
    """

    def __init__(self, mjm, n_sub: int, nconmax: int, njmax: int, device: str | None = None,
                 sensors: bool = False, keyframe: int | None = None):
        import mujoco

        self.wp, self.mjw = import_warp()
        self.device = device or warp_device()
        self.mjm, self.n_sub, self.sensors, self.keyframe = mjm, int(n_sub), bool(sensors), keyframe
        self.nconmax, self.njmax = int(nconmax), int(njmax)
        self.graph_used = False
        with self.wp.ScopedDevice(self.device):
            self.m = self.mjw.put_model(mjm)
        self.m.opt.warn_overflow = 0  # no printing from kernels: `run` checks the overflow bits itself
        self._mjd = mujoco.MjData(mjm)
        self._batch: dict = {}
        t = self.mjw.OverflowType
        self._buffer_bits = int(t.NEFC | t.NJMAX_NNZ | t.BROADPHASE | t.NARROWPHASE | t.CCD)  # not ITERATIONS
        self.overflowed = False

    def _world(self, b: int, n: int, fields: tuple = ()):
        """Device data, buffers and (on CUDA) the captured control step for B = b worlds, N = n steps; with
        `fields`, a model of its own whose fields of those names hold one row per world."""
        key = (b, n, fields)
        if key in self._batch:
            return self._batch[key]
        wp, mjw, k = self.wp, self.mjw, _kernels()
        mjm = self.mjm
        with wp.ScopedDevice(self.device):
            m = mjw.put_model(mjm, batch_sizes={f: b for f in fields}) if fields else self.m
            if fields:
                m.opt.warn_overflow = 0
            d = mjw.put_data(mjm, self._mjd, nworld=b, nconmax=self.nconmax, njmax=self.njmax)
            zeros = lambda c: wp.zeros((b, n, c), dtype=wp.float32)  # noqa: E731
            ns = mjm.nsensordata
            extra = (zeros(ns), zeros(ns), zeros(mjm.nq), zeros(mjm.nv)) if self.sensors else ()
            w = dict(
                d=d,
                ctrl=wp.zeros((b, n, mjm.nu), dtype=wp.float32),
                step=wp.zeros(1, dtype=wp.int32),
                acc=wp.zeros((b, mjm.nv), dtype=wp.float32),
                sacc=wp.zeros((b, max(ns, 1)), dtype=wp.float32),
                out=Records(zeros(mjm.nq), zeros(mjm.nv), zeros(mjm.nv), *extra),
                graph=None,
                m=m,
            )

            def record(src, dst, cols, scale=1.0):
                wp.launch(k["record"], dim=(b, cols), inputs=[src, w["step"], scale], outputs=[dst])

            def control_step():
                o = w["out"]
                wp.launch(k["set_ctrl"], dim=(b, mjm.nu), inputs=[w["ctrl"], w["step"]], outputs=[d.ctrl])
                w["acc"].zero_()
                if self.sensors:
                    w["sacc"].zero_()
                for i in range(self.n_sub):
                    if self.sensors and i == self.n_sub - 1:
                        record(d.qpos, o.qpos_last, mjm.nq)
                        record(d.qvel, o.qvel_last, mjm.nv)
                    mjw.step(m, d)
                    wp.launch(k["accumulate"], dim=(b, mjm.nv), inputs=[d.qfrc_constraint], outputs=[w["acc"]])
                    if self.sensors:
                        wp.launch(k["accumulate"], dim=(b, ns), inputs=[d.sensordata], outputs=[w["sacc"]])
                        if i == 0:
                            record(d.sensordata, o.sensor_first, ns)
                record(d.qpos, o.qpos, mjm.nq)
                record(d.qvel, o.qvel, mjm.nv)
                record(w["acc"], o.qfrc_constraint, mjm.nv, 1.0 / self.n_sub)
                if self.sensors:
                    record(w["sacc"], o.sensor_mean, ns, 1.0 / self.n_sub)
                wp.launch(k["advance"], dim=1, inputs=[w["step"]])

            w["control_step"] = control_step
            control_step()  # compiles every kernel (never inside a capture)
            wp.synchronize_device()
            if wp.get_device(self.device).is_cuda:
                with wp.ScopedCapture() as cap:
                    control_step()
                w["graph"] = cap.graph
        self._batch[key] = w
        return w

    def run(self, ctrl, fields: dict | None = None, qpos=None) -> Records:
        """Steps B worlds from the model's initial state through ctrl (B, N, nu) (NumPy, or JAX on this device).

        `fields`: model field name -> (B, ...) NumPy values, one row per world (MuJoCo Warp's
        batched model fields); `qpos`: (B, nq) start positions in place of the model's.
        Returns the `Records` (Warp arrays on the device, overwritten by the next `run` of
        the same shape). A world whose contacts or constraint rows outgrow their buffers
        reruns the batch with both buffers doubled, so no contact is ever dropped.
        """
        for _ in range(MAX_GROWTH):
            out = self._run(ctrl, fields or {}, qpos)
            if not self.overflowed:
                return out
            self.nconmax, self.njmax = 2 * self.nconmax, 2 * self.njmax
            self._batch.clear()
        raise RuntimeError(f"MuJoCo Warp: contacts still overflow nconmax = {self.nconmax // 2}, "
                           f"njmax = {self.njmax // 2} per world")

    def _run(self, ctrl, fields: dict, qpos) -> Records:
        wp, mjw = self.wp, self.mjw
        b, n = int(ctrl.shape[0]), int(ctrl.shape[1])
        w = self._world(b, n, tuple(sorted(fields)))
        m = w["m"]
        with wp.ScopedDevice(self.device):
            src = self._to_warp(ctrl)
            wp.copy(w["ctrl"], src)
            for name, v in fields.items():  # in place: a captured graph keeps reading the same arrays
                dst = getattr(m, name)
                dst.assign(wp.array(np.ascontiguousarray(v, np.float32), dtype=dst.dtype, device=self.device))
            if self.keyframe is None:
                mjw.reset_data(m, w["d"])
            else:
                mjw.reset_data_keyframe(m, w["d"], self.keyframe)
            if qpos is not None:
                w["d"].qpos.assign(wp.array(np.ascontiguousarray(qpos, np.float32), dtype=wp.float32,
                                            device=self.device))
            w["step"].zero_()
            if w["graph"] is not None:
                for _ in range(n):
                    wp.capture_launch(w["graph"])
                self.graph_used = True
            else:
                for _ in range(n):
                    w["control_step"]()
            wp.synchronize_device()
        self.overflowed = bool(np.any(w["d"].overflow.numpy() & self._buffer_bits))
        return w["out"]

    def _to_warp(self, ctrl):
        wp = self.wp
        if isinstance(ctrl, np.ndarray) or not wp.get_device(self.device).is_cuda:
            return wp.array(np.ascontiguousarray(np.asarray(ctrl), np.float32), dtype=wp.float32, device=self.device)
        import jax
        import jax.numpy as jnp

        return wp.from_jax(jax.block_until_ready(jnp.asarray(ctrl, jnp.float32)))  # JAX's stream done first

    def records(self, rec: Records):
        """The records as JAX arrays on JAX's default device (copies, so the next `run` cannot change them)."""
        import jax.numpy as jnp

        if self.wp.get_device(self.device).is_cuda:
            return Records(*(None if a is None else jnp.array(self.wp.to_jax(a)) for a in rec))
        return Records(*(None if a is None else jnp.asarray(a.numpy()) for a in rec))
