"""Inverse kinematics of the pusher (native MuJoCo, float64) and the workspace check.

The initial joint configuration is solved at construction by damped least squares so
that the pusher is at `x_start` with the face normal along +x2 (tool orientation R_DES);
the straight start-goal line is checked the same way, and an unreachable goal or a start
outside the workspace raises ValueError before any rollout.
"""

import mujoco
import numpy as np

from saphari_jax.envs.arm.config import N_ARM, Q_REST, R_DES, ArmConfig, arm_indices


def rot_error(r: np.ndarray, r_des: np.ndarray, xp=np) -> np.ndarray:
    """(3,) rad, world-frame rotation error from r towards r_des, both (3, 3) (columns = axes).

    e_R = 1/2 sum_i R[:, i] x R_des[:, i] (axis * angle for small errors); xp: np or jnp.
    """
    return 0.5 * xp.sum(xp.cross(r.T, r_des.T), axis=0)


def solve_ik(m: mujoco.MjModel, x: np.ndarray, q_seed: np.ndarray, r_des: np.ndarray = R_DES,
             iters: int = 300, margin: float = 0.0) -> tuple[np.ndarray, float, float]:
    """Damped-least-squares IK of the pusher site to (x, R_des), native MuJoCo, float64.

    Joints are clamped `margin` inside their ranges; the null space pulls towards Q_REST.

    Returns:
      (q (7,) rad, position residual m, rotation residual rad).
    """
    ix = arm_indices(m)
    d = mujoco.MjData(m)
    lo, hi = ix.jnt_range[:, 0] + margin, ix.jnt_range[:, 1] - margin
    q = np.clip(np.asarray(q_seed, float).copy(), lo, hi)
    jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    lam2 = 1e-4
    for it in range(iters):
        d.qpos[ix.qadr] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        e = np.concatenate([x - d.site_xpos[ix.site],
                            rot_error(d.site_xmat[ix.site].reshape(3, 3), r_des)])
        if np.linalg.norm(e[:3]) < 1e-9 and np.linalg.norm(e[3:]) < 1e-9:
            break
        mujoco.mj_jacSite(m, d, jp, jr, ix.site)
        jac = np.vstack([jp[:, ix.dadr], jr[:, ix.dadr]])
        jjt = jac @ jac.T + lam2 * np.eye(6)
        dq = jac.T @ np.linalg.solve(jjt, e)
        null = np.eye(N_ARM) - jac.T @ np.linalg.solve(jjt, jac)
        if it < iters // 2:  # posture pull first, then polish the task residual alone
            dq = dq + 0.1 * null @ (Q_REST - q)
        step = np.linalg.norm(dq)
        if step > 0.2:
            dq *= 0.2 / step
        q = np.clip(q + dq, lo, hi)
    d.qpos[ix.qadr] = q
    mujoco.mj_kinematics(m, d)
    pos_err = float(np.linalg.norm(x - d.site_xpos[ix.site]))
    rot_err = float(np.linalg.norm(rot_error(d.site_xmat[ix.site].reshape(3, 3), r_des)))
    return q, pos_err, rot_err


def reach_check(m: mujoco.MjModel, config: ArmConfig, n_path: int = 8) -> np.ndarray:
    """IK at x_start (the initial joint configuration) and along the start-goal line.

    Raises ValueError naming x_start or x_goal when a point cannot be reached with the
    tool orientation R_DES inside the joint ranges (minus `limit_margin`).
    """
    x_start, x_goal = np.asarray(config.x_start, float), np.asarray(config.x_goal, float)
    shoulder = np.array([0.0, 0.0, 0.31])
    wrist_offset = 0.178  # m, pusher point to the wrist centre (link6 origin), tool pointing down
    reach = 0.40 + 0.39  # m, shoulder to wrist centre fully stretched

    def fail(name, x, why):
        raise ValueError(
            f"ArmConfig.{name} = {tuple(float(v) for v in x)} is outside the arm's workspace "
            f"(pusher at that point with the face normal along +x2): {why}"
        )

    q = Q_REST.copy()
    for name, x in (("x_start", x_start), ("x_goal", x_goal)):
        dist = np.linalg.norm(x + np.array([0.0, 0.0, wrist_offset]) - shoulder)
        if dist > reach:
            fail(name, x, f"the wrist centre would be {dist:.3f} m from the shoulder, reach {reach:.2f} m")
    q_start = None
    for s in np.linspace(0.0, 1.0, n_path + 1):
        x = x_start + s * (x_goal - x_start)
        q, e_p, e_r = solve_ik(m, x, q, margin=config.limit_margin)
        if e_p > config.ik_tol or e_r > config.ik_tol:
            name = "x_start" if s == 0.0 else "x_goal"
            where = "" if s in (0.0, 1.0) else f" at {s:.0%} of the way from x_start"
            fail(name, x_goal if name == "x_goal" else x_start,
                 f"IK residual {e_p:.2e} m / {e_r:.2e} rad{where} "
                 f"(joint ranges minus {config.limit_margin} rad)")
        if q_start is None:
            q_start = q.copy()
    return q_start
