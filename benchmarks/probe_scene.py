"""Why the pushing scene is what it is: hand-made policies under the paper's cost, per scene.

    python -m benchmarks.probe_scene                       # the named scenes
    python -m benchmarks.probe_scene --grid                # box mass x friction around "edge"

For each scene, CDMP policies (p = 10, Sigma 0.3 s^2, K = 400 N/m, kappa_v = 40 N s/m)
whose attractors are fitted through the basis to
  * the five default demonstrations (minimum-jerk reaches, `experiments.push`),
  * constant-velocity ramps from X_START to X_GOAL at 0.1, 0.15, 0.2, 0.3 m/s starting at
    the planned t_on,
run on the native backend (MuJoCo C, float64) and are scored by the project's own cost
(`costs.pushing_cost`, eqs. 22-24, window reading). Printed per policy: each running term
summed over the rollout, the terminal cost, the total, the window velocity error
mean |v2 - 0.1| and peak v2, the lag of x2 behind x_d2 at the first contact, and the box
travel. Writes benchmarks/results/probe_scene.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from experiments import push  # noqa: E402
from saphari_jax.basis import make_basis  # noqa: E402
from saphari_jax.cdmp import CDMPParams  # noqa: E402
from saphari_jax.costs import pushing_cost  # noqa: E402
from saphari_jax.demos import fit_cdmp  # noqa: E402
from saphari_jax.envs import pushing  # noqa: E402
from saphari_jax.engine.native import native_batched_rollout  # noqa: E402

OUT = Path(__file__).parent / "results" / "probe_scene.json"
RAMPS = (0.1, 0.15, 0.2, 0.3)  # m/s


def candidates(cfg: push.PushConfig, basis):
    """name -> CDMPParams (p, ...) of the hand-made policies."""
    _, _, _, _, _, theta_b, _ = push.build(cfg)
    out = {f"demo_{s}": jax.tree.map(lambda a, i=i: a[i], theta_b) for i, s in enumerate(cfg.seeds)}
    t = np.asarray(basis.t)
    x0, xg = pushing.X_START, pushing.X_GOAL
    t_on, _ = push.target_window(cfg)
    length = float(xg[1] - x0[1])
    for v in RAMPS:
        s = np.clip((t - t_on) / (length / v), 0.0, 1.0)
        path = x0 + s[:, None] * (xg - x0)
        out[f"ramp_{v:g}"] = fit_cdmp(jnp.asarray(path)[None], basis, kappa_init=cfg.kappa_init, kappa_v=cfg.kappa_v)
    return out


def score(cfg: push.PushConfig, physics: dict) -> dict:
    cfg = dataclasses.replace(cfg, physics=physics)
    pcfg = cfg.physics_config()
    basis = make_basis(cfg.n_basis, pcfg.duration, pcfg.dt, cfg.basis_variance)
    cands = candidates(cfg, basis)
    w = push.make_weights(cfg, jnp.float64)
    names = list(cands)
    theta = jax.tree.map(lambda *a: jnp.stack(a), *cands.values())
    params = CDMPParams(theta.theta_x[:, None], theta.theta_p[:, None], theta.kappa_v)
    keys = jax.random.split(jax.random.key(0), len(names))
    res = native_batched_rollout(pcfg, basis, pushing_cost("force"), trace=True)(params, w, keys)
    rows = {}
    met = jax.device_get(res.metrics)
    xd = np.asarray(res.trace.obs.xd)
    x = np.asarray(res.trace.obs.x)
    xdes = np.asarray(res.trace.action.x_d)
    box = np.asarray(res.trace.obs.x_obj)
    win = met["in_window"] > 0.5
    for i, n in enumerate(names):
        terms = {
            "acc": float(w.w_acc * met["acc"][i].sum()),
            "gain": float(w.w_gain * met["k_eig"][i].sum()),
            "ext": float(w.w_ext * met["f_ext"][i].sum()),
            "vel": float(w.w_vel * met["vel_err"][i].sum()),
            "phi": float(res.phi[i]),
        }
        v2 = xd[i, :, 1]
        touch = np.nonzero(met["f_ext"][i] > 0.05)[0]
        i0 = int(touch[0]) if len(touch) else 0
        lag = xdes[i, :, 1] - x[i, :, 1]
        rows[n] = {
            **terms, "total": float(sum(terms.values())),
            "window_err": float(np.mean(np.abs(v2[win[i]] - cfg.v_target))),
            "peak_v2": float(v2.max()),
            "first_contact_s": float((i0 + 1) * pcfg.dt),
            "lag_after_contact_m": float(lag[i0:i0 + 100].max()),
            "f_ext_mean": float(met["f_ext"][i].mean()),
            "box_travel": float(np.linalg.norm(box[i, -1] - box[i, 0])),
            "max_pusher_z": float(x[i, :, 2].max()),
        }
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--grid", action="store_true", help="box mass x friction around the edge scene")
    args = ap.parse_args()
    cfg = push.PushConfig(backend="native")
    settings = [{"scene": "edge"}, {"scene": "cube"}]
    if args.grid:
        settings = [{"scene": "edge", "box_mass": m, "box_friction": mu}
                    for m in (0.25, 0.5, 1.0, 2.0) for mu in (0.3, 0.5, 0.8)]
    results = []
    for phys in settings:
        rows = score(cfg, phys)
        results.append({"physics": phys, "policies": rows})
        print(f"== {phys}")
        for n, r in rows.items():
            print(f"  {n:10s} acc {r['acc']:.2e} gain {r['gain']:.2e} ext {r['ext']:.2e} vel {r['vel']:.2e} "
                  f"phi {r['phi']:.2e} TOTAL {r['total']:.3e} | win err {r['window_err']:.4f} peak "
                  f"{r['peak_v2']:.3f} lag {r['lag_after_contact_m'] * 100:.1f} cm box {r['box_travel']:.3f} m")
    OUT.parent.mkdir(parents=True, exist_ok=True)
    name = OUT.with_name("probe_scene_grid.json") if args.grid else OUT
    name.write_text(json.dumps(results, indent=1))
    print(f"wrote {name}")


if __name__ == "__main__":
    main()
