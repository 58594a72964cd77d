"""Per-rollout variability of the pushing scene: the box's friction, mass and placement, and a perturbing force.

A real push never meets the same box twice: its placement is approximate, a table's friction
changes from trial to trial, contacts come and go. Each family here is a range [lo, hi] of
offsets from the scene's nominal value ([0, 0]: off), drawn uniformly or from a normal
distribution clipped to the range (`vary_distribution`):

* `vary_friction`: added to the box's sliding friction (every surface that uses it);
* `vary_mass`: kg added to the box's mass (its inertia scales with it);
* `vary_along`, `vary_across`: m the box starts shifted along and across the push;
* `perturb_force`: N, the size of a force pulse of `perturb_duration` s with a random sign,
  on the end-effector or on the box (`perturb_on`), across or along the push
  (`perturb_direction`), starting at a uniform time inside eq. (24)'s window.

`draw` makes the values in JAX from a key, so every engine sees the same numbers.
`drawn_models` turns them into MuJoCo models (MuJoCo C recomputes the mass-dependent
constants), from which the native backend takes one model per rollout and MuJoCo Warp its
batched model fields; `start_states` shifts the box in the initial states.
"""

from __future__ import annotations

import copy
import dataclasses
from typing import NamedTuple

import mujoco
import numpy as np

from saphari_jax import config
from saphari_jax.config import setting
from saphari_jax.envs import scene as scenes

DISTRIBUTIONS = ("uniform", "normal")
TARGETS = ("ee", "box")
DIRECTIONS = ("across", "along")
MIN_FRICTION = 1e-5  # MuJoCo's smallest friction coefficient (mjMINMU)
PERTURB = "perturb"  # the actuator that applies the perturbing force (scene actuator, ctrl in N)
STICK_SLIP = "box_stick_slip"  # the actuator that lowers the box's friction once it slides (`pushing.mj_spec`)
FAMILIES = ("vary_friction", "vary_mass", "vary_along", "vary_across", "perturb_force")


def _range(help: str, unit: str, lo: float, hi: float):
    return setting((0.0, 0.0), help + "; 0 0: off", kind="reals", size=2, unit=unit, lo=lo, hi=hi)


@dataclasses.dataclass(frozen=True)
class VariabilityFields:
    """The variability fields of `PushingConfig` (module docstring); all off by default."""

    vary_friction: tuple = _range("range added to the box's friction in each draw", "", -2.0, 2.0)
    vary_mass: tuple = _range("range added to the box's mass in each draw", "kg", -50.0, 50.0)
    vary_along: tuple = _range("range of the box's start shift along the push", "m", -0.2, 0.2)
    vary_across: tuple = _range("range of the box's start shift across the push", "m", -0.2, 0.2)
    perturb_force: tuple = _range("range of the size of a perturbing force pulse (random sign, random start "
                                  "inside eq. (24)'s window)", "N", 0.0, 200.0)
    perturb_on: str = setting("ee", "what the perturbing force pushes: ee (the end-effector) or box",
                              choices=TARGETS)
    perturb_direction: str = setting("across", "direction of the perturbing force: across or along the push",
                                     choices=DIRECTIONS)
    perturb_duration: float = setting(0.2, "length of the perturbing force pulse", unit="s", lo=0, hi=10,
                                      lo_open=True)
    vary_distribution: str = setting("uniform", "how each range is drawn: uniform, or normal (centred, a "
                                     "quarter of the range a standard deviation, clipped to it)",
                                     choices=DISTRIBUTIONS)

    @property
    def varies(self) -> bool:
        """Any family is on."""
        return any(tuple(getattr(self, f)) != (0.0, 0.0) for f in FAMILIES)

    def check_variability(self, prefix: str) -> None:
        """Ranges ordered, and drawn values physical: friction within MuJoCo's range, a positive mass, a box that
        starts clear of the pusher and inside its fences. Raises `config.InputError` naming the field."""
        for f in FAMILIES:
            lo, hi = getattr(self, f)
            if lo > hi:
                config.refuse(f, list(getattr(self, f)), "a range [lo, hi] with lo <= hi", prefix)
        s = self.scene_spec
        lo, hi = self.vary_friction
        if s.box_friction + lo < MIN_FRICTION or s.box_friction + hi > 2.0:
            config.refuse("vary_friction", list(self.vary_friction), f"offsets keeping the box's friction "
                          f"{s.box_friction:g} + offset within MuJoCo's [{MIN_FRICTION:g}, 2]", prefix)
        lo, _ = self.vary_mass
        if s.box_mass + lo <= 0:
            config.refuse("vary_mass", list(self.vary_mass), f"offsets keeping the box's mass {s.box_mass:g} kg + "
                          "offset above 0 kg (a negative mass)", prefix)
        lo, _ = self.vary_along
        if lo <= -scenes.BOX_GAP:
            config.refuse("vary_along", list(self.vary_along), f"a lower bound above -{scenes.BOX_GAP:g} m (the "
                          "box starts that far ahead of the pusher)", prefix)
        if s.fence:
            lo, hi = self.vary_across
            if lo <= -scenes.FENCE_GAP or hi >= scenes.FENCE_GAP:
                config.refuse("vary_across", list(self.vary_across), f"within (-{scenes.FENCE_GAP:g}, "
                              f"{scenes.FENCE_GAP:g}) m (the box's fences stand that far beside it)", prefix)


class Draws(NamedTuple):
    """M draws of the scene (leading axis M)."""

    friction: object  # (M,) the box's friction coefficient
    mass: object  # (M,) kg, the box's mass
    shift: object  # (M, 3) m, the box's start shift in the world frame
    force: object  # (M, N) N, signed size of the perturbing force in each control step (0 outside the pulse)


def push_frame(x_start, x_goal) -> tuple[np.ndarray, np.ndarray]:
    """(along, across), each (3,): the push's horizontal unit direction and its horizontal normal."""
    u = scenes.channel_direction(x_start, x_goal)
    return u, np.array([-u[1], u[0], 0.0])


def force_direction(cfg, x_start, x_goal) -> np.ndarray:
    """(3,) unit direction of the perturbing force of `cfg`."""
    along, across = push_frame(x_start, x_goal)
    return across if cfg.perturb_direction == "across" else along


def draw(key, cfg, n: int, window: tuple, x_start, x_goal, scale=1.0, dtype=None) -> Draws:
    """`n` draws of `cfg`'s variability (traceable in `key` and `scale`).

    Args:
      key: PRNG key (the same key gives the same draws on every engine).
      cfg: a `PushingConfig`.
      n: M, how many draws.
      window: s, eq. (24)'s [t_on, t_off]: the perturbing pulse starts uniformly in
        [t_on, t_off - perturb_duration].
      x_start, x_goal: (3,) m, the push's start and goal (its direction).
      scale: () 1 draws the ranges, 0 the nominal scene every time (a deterministic control
        that shares the compiled program).
    """
    import jax
    import jax.numpy as jnp

    dtype = dtype or jax.dtypes.canonicalize_dtype(jnp.float64)
    k = jax.random.split(key, 7)
    s = cfg.scene_spec

    def pick(kk, rng, shape=(n,)):
        lo, hi = (jnp.asarray(v, dtype) for v in rng)
        if cfg.vary_distribution == "uniform":
            v = jax.random.uniform(kk, shape, dtype, lo, hi)
        else:
            v = jnp.clip(0.5 * (lo + hi) + 0.25 * (hi - lo) * jax.random.normal(kk, shape, dtype), lo, hi)
        return scale * v

    along, across = (jnp.asarray(a, dtype) for a in push_frame(x_start, x_goal))
    shift = pick(k[2], cfg.vary_along)[:, None] * along + pick(k[3], cfg.vary_across)[:, None] * across
    size = pick(k[4], cfg.perturb_force)
    sign = jnp.where(jax.random.bernoulli(k[5], 0.5, (n,)), 1.0, -1.0).astype(dtype)
    t_on, t_off = float(window[0]), float(window[1])
    latest = max(t_on, t_off - cfg.perturb_duration)
    onset = jax.random.uniform(k[6], (n,), dtype, t_on, latest)
    t = jnp.arange(cfg.n_steps, dtype=dtype) * cfg.dt  # s, start of each control step
    pulse = (t[None] >= onset[:, None]) & (t[None] < onset[:, None] + cfg.perturb_duration)
    return Draws(friction=s.box_friction + pick(k[0], cfg.vary_friction),
                 mass=s.box_mass + pick(k[1], cfg.vary_mass),
                 shift=shift, force=jnp.where(pulse, (sign * size)[:, None], 0.0))


def add_perturbation(spec: mujoco.MjSpec, cfg, x_start, x_goal) -> None:
    """Adds the `PERTURB` actuator (ctrl = force in N) along `force_direction`: on a fixed tendon over the
    end-effector's or the upright box's slides, or on the free box's joint with a world-frame gear; a no-op
    when `perturb_force` is off."""
    if tuple(cfg.perturb_force) == (0.0, 0.0):
        return
    u = force_direction(cfg, x_start, x_goal)
    if cfg.perturb_on == "box" and cfg.box_joint == "free":
        a = spec.add_actuator(name=PERTURB, trntype=mujoco.mjtTrn.mjTRN_JOINT, target="box")
        a.gear = [u[0], u[1], 0.0, 0.0, 0.0, 0.0]
    else:
        joints = ["pusher_x1", "pusher_x2"] if cfg.perturb_on == "ee" else ["box_x1", "box_x2"]
        t = spec.add_tendon(name=PERTURB)
        for j, c in zip(joints, u[:2]):
            if c != 0.0:
                t.wrap_joint(j, float(c))
        a = spec.add_actuator(name=PERTURB, trntype=mujoco.mjtTrn.mjTRN_TENDON, target=PERTURB)
    a.gaintype, a.biastype = mujoco.mjtGain.mjGAIN_FIXED, mujoco.mjtBias.mjBIAS_NONE
    a.gainprm[:3] = [1.0, 0.0, 0.0]


def perturbs_ee(cfg) -> bool:
    """The perturbing force is on and acts on the end-effector (its sensed contact force excludes it)."""
    return tuple(cfg.perturb_force) != (0.0, 0.0) and cfg.perturb_on == "ee"


def _friction_geoms(m: mujoco.MjModel, mu0: float) -> np.ndarray:
    """Geoms whose sliding friction is the box's (the box, table, pusher, fences, the upright box's foot)."""
    return np.flatnonzero(np.isclose(m.geom_friction[:, 0], mu0, rtol=0, atol=1e-12))


def drawn_models(m: mujoco.MjModel, cfg, friction: np.ndarray, mass: np.ndarray) -> list:
    """One copy of `m` per draw with the box's friction and mass set (inertia scaled with the mass, the
    upright box's torsional friction with the friction, the stick-slip force with both), and MuJoCo's
    mass-dependent constants recomputed (`mj_setConst`)."""
    s = cfg.scene_spec
    geoms = _friction_geoms(m, s.box_friction)
    box = m.body("box").id
    torsion = [m.geom(g).id for g in ("table", "box_foot")] if cfg.box_joint == "upright" else []
    out = []
    d = mujoco.MjData(m)
    for mu, mass_i in zip(np.asarray(friction, float), np.asarray(mass, float)):
        mi = copy.copy(m)
        mi.geom_friction[geoms, 0] = mu
        for g in torsion:  # the upright box's foot: torsional friction proportional to the sliding one
            mi.geom_friction[g, 1] = m.geom_friction[g, 1] * mu / s.box_friction
        mi.body_mass[box] = mass_i
        mi.body_inertia[box] = m.body_inertia[box] * mass_i / s.box_mass
        if cfg.friction_drop > 0:
            a = mi.actuator(STICK_SLIP).id
            df = cfg.friction_drop * mu * mass_i * 9.81
            mi.actuator_forcerange[a] = [-df, df]
            mi.actuator_biasprm[a, 2] = df / cfg.slip_speed
        mujoco.mj_setConst(mi, d)
        out.append(mi)
    return out


# the model fields `drawn_models` changes: MuJoCo Warp takes them batched, one row per world
BATCHED_FIELDS = ("geom_friction", "body_mass", "body_inertia", "body_subtreemass", "body_invweight0",
                  "dof_invweight0", "actuator_forcerange", "actuator_biasprm", "tendon_invweight0",
                  "actuator_acc0")


def start_states(m: mujoco.MjModel, state0: np.ndarray, shift: np.ndarray) -> np.ndarray:
    """(M, nstate) full-physics start states: `state0` (time, qpos, ...) with the box moved by shift (M, 3) m."""
    idx, _ = scenes.box_centre_map(m)
    out = np.repeat(np.asarray(state0, float)[None], len(shift), axis=0)
    out[:, 1 + idx] += np.asarray(shift, float)
    return out
