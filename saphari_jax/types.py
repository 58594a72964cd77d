"""The protocols shared by the maths, the envs and the engine (no logic, no imports of them).

* `Obs`, `Action`: what a policy and a cost see, and what a policy returns, per control step.
* `Env`: a task's physics as pure functions; `Policy`; `Cost`.
* `Trace`, `RolloutResult`: what one rollout returns.
* `NativeBackendError`: a policy or setting the native (MuJoCo C) backend cannot run.
"""

from typing import Any, Callable, NamedTuple, Optional

import jax


class Obs(NamedTuple):
    """What a policy and a cost see of the physics after a control step."""

    x: jax.Array  # (m,) m, end-effector position
    xd: jax.Array  # (m,) m/s, end-effector velocity
    xdd: jax.Array  # (m,) m/s^2, acceleration over the last control period; envs return
    # zeros and the engine fills it in as (xd_{i+1} - xd_i) / dt, the same for every env
    f_ext: jax.Array  # (m,) N, external (contact) force acting on the end-effector
    t: Any = None  # () s, time at this observation; filled in by the engine
    x_obj: Any = None  # (3,) m, centre of the pushed object where the task has one (else None)


class Action(NamedTuple):
    """A policy's output at one control step."""

    x_d: jax.Array  # (m,) m, desired position x_d(t), eq. (12)
    k: jax.Array  # (m, m) N/m, stiffness K(t), eq. (13)
    command: jax.Array  # (m,) N, impedance command K (x_d - x) - kappa_v xd, eq. (11)
    kappa_v: jax.Array  # () N s/m, damping; lets an env re-evaluate the impedance law
    # K (x_d - x) - kappa_v xd at its physics rate (substeps) as a real 1 kHz controller does


class Env(NamedTuple):
    """A task as pure functions over its (pytree) physics state.

    Attributes:
      name: registry name.
      m: task-space dimension.
      dt: s, control period (one `step` call).
      n_steps: N, control steps per rollout (static).
      reset: key -> initial state.
      observe: state -> `Obs`.
      step: (state, action: Action) -> state one control period later. A simple env
        applies `action.command`; a physics env may re-evaluate the impedance law
        from (x_d, k, kappa_v) at every substep.
      bound: m, a rollout whose |x| exceeds this (or turns non-finite) has diverged.
      model: the physics model the functions close over, where the env has one (an
        `mjx.Model`); `envs.pushing.make_env_from_model` builds the same env around
        another one, e.g. a traced slice of a batched model under `jax.vmap`.
    """

    name: str
    m: int
    dt: float
    n_steps: int
    reset: Callable[[jax.Array], Any]
    observe: Callable[[Any], Obs]
    step: Callable[[Any, Action], Any]
    bound: float = 10.0
    model: Any = None


class Policy(NamedTuple):
    """A policy: `init(params, key) -> pstate`, `act(params, pstate, i, obs) -> (Action, pstate)`."""

    init: Callable[[Any, jax.Array], Any]
    act: Callable[[Any, Any, jax.Array, Obs], tuple[Action, Any]]


class Cost(NamedTuple):
    """A task cost.

    step: (cost_params, obs_next, action) -> (q, metrics) with q a scalar state cost
      and metrics a dict of scalars (kept per step, e.g. velocity error, |f_ext|).
    terminal: (cost_params, obs_N) -> phi, the terminal cost.
    control_weight: cost_params -> R (m, m), the control weight of eq. (14); the
      control cost 1/2 command^T R command is kept apart from q because eq. (15)
      sums it from i+1.
    """

    step: Callable[[Any, Obs, Action], tuple[jax.Array, dict]]
    terminal: Callable[[Any, Obs], jax.Array]
    control_weight: Callable[[Any], jax.Array]


class Trace(NamedTuple):
    """Per-step traces, recorded only when asked for."""

    obs: Obs  # leaves (N, ...): observation after each step
    action: Action  # leaves (N, ...)


class RolloutResult(NamedTuple):
    """One rollout's costs. Batched with vmap every leaf gains a leading axis."""

    q: jax.Array  # (N,) state cost q_{t_i}, eq. (14)
    ctrl: jax.Array  # (N,) control cost 1/2 command^T R command, eq. (14)
    phi: jax.Array  # () terminal cost phi_{t_N}; +inf if the rollout diverged
    metrics: dict  # name -> (N,) per-step scalars
    diverged: jax.Array  # () bool: state left env.bound or turned non-finite
    trace: Optional[Trace]  # per-step traces when trace=True, else None


class NativeBackendError(ValueError):
    """A policy or setting the native backend cannot run (use the MJX backend)."""
