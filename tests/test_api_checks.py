"""The public API refuses a wrong argument in one line naming it, and accepts every right one.

Each refusal case is (id, call, exception type, where the message starts, the argument it names).
"""

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

import saphari_jax as sj
from saphari_jax.cdmp import CDMPParams
from saphari_jax.cpi2 import CPI2Hyper
from saphari_jax.envs import toy
from saphari_jax.noise import _sample_p

B = sj.make_basis(6, 0.5, 0.01, 0.02)  # N = 50 steps, p = 6
N, P, M = 50, 6, 3
TX = jnp.zeros((P, M))
TP = jnp.tile(100.0 * jnp.eye(M), (P, 1, 1))
THETA = CDMPParams(TX, TP, jnp.asarray(10.0))
KEY = jax.random.key(0)
X0, XG = jnp.zeros(M), jnp.array([0.0, 0.1, 0.0])
DEMO = np.zeros((1, N, M))
STD = jnp.ones(P)
GOAL = (-0.5087, 0.4232, 0.0501)
LEARNER = sj.cpi2(B, 6, 3)  # K - sigma = 3 new rollouts per tell


def _tell(q=None, ctrl=None, phi=None):
    state = LEARNER.init(THETA)
    params, state = LEARNER.ask(KEY, state)
    z = jnp.zeros((3, N))
    return LEARNER.tell(state, params, z if q is None else q, z if ctrl is None else ctrl,
                        jnp.zeros(3) if phi is None else phi)


def _init(theta=THETA, hyp=None):
    return LEARNER.init(theta, hyp)


def _theta(**kw):
    return THETA._replace(**kw)


def _hyp(**kw):
    return sj.hyper()._replace(**{k: jnp.asarray(v) for k, v in kw.items()})


def _update():
    env = toy.make_env(duration=0.5, dt=0.01)
    return sj.make_update(LEARNER, env, B, toy.toy_cost())


def _roll():
    return sj.batched_rollout(toy.make_env(duration=0.5, dt=0.01), sj.cdmp_policy(B), toy.toy_cost())


THETA2 = CDMPParams(jnp.zeros((P, 2)), jnp.tile(100.0 * jnp.eye(2), (P, 1, 1)), jnp.asarray(10.0))  # the toy's m


def _asked():
    return LEARNER.ask(KEY, LEARNER.init(THETA2))[0]  # 3 rollouts' parameters


SPHERE = sj.sphere(jnp.array([0.3, 0.0, 0.0]), 0.1)
NOT_PSD = TP.at[2].set(-jnp.eye(M))
ASYM = TP.at[1, 0, 1].add(10.0)

CASES = [
    # hyper
    ("hyper-xi_x-negative", lambda: sj.hyper(xi_x=-0.01), ValueError, "hyper", "xi_x"),
    ("hyper-xi_x-array-negative", lambda: sj.hyper(xi_x=np.array([0.01, -1.0])), ValueError, "hyper", "xi_x"),
    ("hyper-xi_x-str", lambda: sj.hyper(xi_x="0.01"), TypeError, "hyper", "xi_x"),
    ("hyper-xi_x-complex", lambda: sj.hyper(xi_x=1j), TypeError, "hyper", "xi_x"),
    ("hyper-p_factor-nan", lambda: sj.hyper(p_factor=float("nan")), ValueError, "hyper", "p_factor"),
    ("hyper-p_factor-negative", lambda: sj.hyper(p_factor=-0.02), ValueError, "hyper", "p_factor"),
    ("hyper-decay-zero", lambda: sj.hyper(decay=0.0), ValueError, "hyper", "decay"),
    ("hyper-decay-above-one", lambda: sj.hyper(decay=1.5), ValueError, "hyper", "decay"),
    ("hyper-decay-bool", lambda: sj.hyper(decay=True), TypeError, "hyper", "decay"),
    ("hyper-h_lambda-zero", lambda: sj.hyper(h_lambda=0.0), ValueError, "hyper", "h_lambda"),
    ("hyper-h_lambda-inf", lambda: sj.hyper(h_lambda=float("inf")), ValueError, "hyper", "h_lambda"),
    ("hyper-h_lambda-float32-overflow", lambda: sj.hyper(h_lambda=1e39, dtype=jnp.float32), ValueError, "hyper",
     "h_lambda"),
    ("hyper-shapes-disagree", lambda: sj.hyper(xi_x=[0.01, 0.02], p_factor=[0.1, 0.2, 0.3]), ValueError, "hyper",
     "p_factor"),
    ("hyper-dtype-int", lambda: sj.hyper(dtype=jnp.int32), ValueError, "hyper", "dtype"),
    ("hyper-dtype-junk", lambda: sj.hyper(dtype="nope"), TypeError, "hyper", "dtype"),
    ("validate_hyper-not-hyper", lambda: sj.validate_hyper({"xi_x": 0.01}), TypeError, "validate_hyper", "h"),
    # cpi2
    ("cpi2-basis-type", lambda: sj.cpi2("basis"), TypeError, "cpi2", "basis"),
    ("cpi2-n_rollouts-one", lambda: sj.cpi2(B, n_rollouts=1, n_reuse=0), ValueError, "cpi2", "n_rollouts"),
    ("cpi2-n_rollouts-float", lambda: sj.cpi2(B, n_rollouts=10.0), TypeError, "cpi2", "n_rollouts"),
    ("cpi2-n_rollouts-bool", lambda: sj.cpi2(B, n_rollouts=True, n_reuse=0), TypeError, "cpi2", "n_rollouts"),
    ("cpi2-n_reuse-above-half", lambda: sj.cpi2(B, n_rollouts=10, n_reuse=6), ValueError, "cpi2", "n_reuse"),
    ("cpi2-n_reuse-negative", lambda: sj.cpi2(B, n_reuse=-1), ValueError, "cpi2", "n_reuse"),
    ("cpi2-noise_model-unknown", lambda: sj.cpi2(B, noise_model="gaussian"), ValueError, "cpi2", "noise_model"),
    ("cpi2-noise_model-none", lambda: sj.cpi2(B, noise_model=None), TypeError, "cpi2", "noise_model"),
    ("cpi2-per_step_noise-str", lambda: sj.cpi2(B, per_step_noise="yes"), TypeError, "cpi2", "per_step_noise"),
    ("cpi2-fixed_ends-int", lambda: sj.cpi2(B, fixed_ends=1), TypeError, "cpi2", "fixed_ends"),
    ("cpi2-optimizer-str", lambda: sj.cpi2(B, optimizer="adam"), TypeError, "cpi2", "optimizer"),
    # CPI2.init
    ("init-theta-tuple", lambda: _init(tuple(THETA)), TypeError, "CPI2.init", "theta"),
    ("init-theta_x-wrong-p", lambda: _init(_theta(theta_x=jnp.zeros((P + 1, M)))), ValueError, "CPI2.init",
     "theta_x"),
    ("init-theta_x-int", lambda: _init(_theta(theta_x=TX.astype(jnp.int32))), ValueError, "CPI2.init", "theta_x"),
    ("init-theta_x-1d", lambda: _init(_theta(theta_x=jnp.zeros(P))), ValueError, "CPI2.init", "theta_x"),
    ("init-theta_p-wrong-m", lambda: _init(_theta(theta_p=TP[:, :2, :2])), ValueError, "CPI2.init", "theta_p"),
    ("init-theta_p-dtype-mismatch", lambda: _init(_theta(theta_p=np.asarray(TP, np.float64))), ValueError,
     "CPI2.init", "theta_p"),
    ("init-kappa_v-vector", lambda: _init(_theta(kappa_v=jnp.ones(3))), ValueError, "CPI2.init", "kappa_v"),
    ("init-kappa_v-negative", lambda: _init(_theta(kappa_v=jnp.asarray(-1.0))), ValueError, "CDMPParams",
     "kappa_v"),
    ("init-theta_p-not-psd", lambda: _init(_theta(theta_p=NOT_PSD)), ValueError, "CDMPParams", "theta_p"),
    ("init-theta_p-asymmetric", lambda: _init(_theta(theta_p=ASYM)), ValueError, "CDMPParams", "theta_p"),
    ("init-theta_x-nan", lambda: _init(_theta(theta_x=TX.at[0, 0].set(jnp.nan))), ValueError, "CDMPParams",
     "theta_x"),
    ("init-hyp-dict", lambda: _init(hyp={"xi_x": 0.01}), TypeError, "CPI2.init", "hyp"),
    ("init-hyp-not-scalar", lambda: _init(hyp=sj.hyper(xi_x=[0.01, 0.02])), ValueError, "CPI2.init", "hyp.xi_x"),
    ("init-hyp-decay-range", lambda: _init(hyp=_hyp(decay=2.0)), ValueError, "CPI2.init", "hyp.decay"),
    ("init-hyp-h_lambda-nan", lambda: _init(hyp=_hyp(h_lambda=jnp.nan)), ValueError, "CPI2.init", "hyp.h_lambda"),
    # CPI2.tell
    ("tell-q-shape", lambda: _tell(q=jnp.zeros((3, N - 1))), ValueError, "CPI2.tell", "q"),
    ("tell-ctrl-shape", lambda: _tell(ctrl=jnp.zeros((4, N))), ValueError, "CPI2.tell", "ctrl"),
    ("tell-phi-shape", lambda: _tell(phi=jnp.zeros((3, 1))), ValueError, "CPI2.tell", "phi"),
    # synthetic_demos
    ("demos-key-int", lambda: sj.synthetic_demos(0, B.t, X0, XG), TypeError, "synthetic_demos", "key"),
    ("demos-key-batch", lambda: sj.synthetic_demos(jax.random.split(KEY), B.t, X0, XG), ValueError,
     "synthetic_demos", "key"),
    ("demos-t-2d", lambda: sj.synthetic_demos(KEY, B.t[None], X0, XG), ValueError, "synthetic_demos", "t"),
    ("demos-t-nan", lambda: sj.synthetic_demos(KEY, B.t.at[3].set(jnp.nan), X0, XG), ValueError, "synthetic_demos",
     "t"),
    ("demos-x_start-scalar", lambda: sj.synthetic_demos(KEY, B.t, 0.0, XG), ValueError, "synthetic_demos",
     "x_start"),
    ("demos-x_goal-dimension", lambda: sj.synthetic_demos(KEY, B.t, X0, XG[:2]), ValueError, "synthetic_demos",
     "x_goal"),
    ("demos-x_goal-inf", lambda: sj.synthetic_demos(KEY, B.t, X0, XG.at[0].set(jnp.inf)), ValueError,
     "synthetic_demos", "x_goal"),
    ("demos-n_demos-zero", lambda: sj.synthetic_demos(KEY, B.t, X0, XG, n_demos=0), ValueError, "synthetic_demos",
     "n_demos"),
    ("demos-n_demos-float", lambda: sj.synthetic_demos(KEY, B.t, X0, XG, n_demos=2.0), TypeError,
     "synthetic_demos", "n_demos"),
    ("demos-t_start-negative", lambda: sj.synthetic_demos(KEY, B.t, X0, XG, t_start=-1.0), ValueError,
     "synthetic_demos", "t_start"),
    ("demos-t_move-zero", lambda: sj.synthetic_demos(KEY, B.t, X0, XG, t_move=0.0), ValueError, "synthetic_demos",
     "t_move"),
    ("demos-timing_jitter-negative", lambda: sj.synthetic_demos(KEY, B.t, X0, XG, timing_jitter=-0.1), ValueError,
     "synthetic_demos", "timing_jitter"),
    ("demos-lateral_std-nan", lambda: sj.synthetic_demos(KEY, B.t, X0, XG, lateral_std=float("nan")), ValueError,
     "synthetic_demos", "lateral_std"),
    ("demos-tremor_std-str", lambda: sj.synthetic_demos(KEY, B.t, X0, XG, tremor_std="0"), TypeError,
     "synthetic_demos", "tremor_std"),
    # fit_cdmp
    ("fit-demos-wrong-N", lambda: sj.fit_cdmp(DEMO[:, :40], B), ValueError, "fit_cdmp", "demos"),
    ("fit-demos-1d", lambda: sj.fit_cdmp(DEMO[0, :, 0], B), ValueError, "fit_cdmp", "demos"),
    ("fit-demos-empty", lambda: sj.fit_cdmp(DEMO[:0], B), ValueError, "fit_cdmp", "demos"),
    ("fit-demos-nan", lambda: sj.fit_cdmp(np.where(np.arange(N)[None, :, None] == 5, np.nan, DEMO), B), ValueError,
     "fit_cdmp", "demos"),
    ("fit-demos-str", lambda: sj.fit_cdmp([["a"]], B), TypeError, "fit_cdmp", "demos"),
    ("fit-demos-traced", lambda: jax.jit(lambda d: sj.fit_cdmp(d, B))(DEMO), TypeError, "fit_cdmp", "demos"),
    ("fit-basis-none", lambda: sj.fit_cdmp(DEMO, None), TypeError, "fit_cdmp", "basis"),
    ("fit-kappa_init-negative", lambda: sj.fit_cdmp(DEMO, B, kappa_init=-1.0), ValueError, "fit_cdmp",
     "kappa_init"),
    ("fit-kappa_v-nan", lambda: sj.fit_cdmp(DEMO, B, kappa_v=float("nan")), ValueError, "fit_cdmp", "kappa_v"),
    ("fit-kappa_range-reversed", lambda: sj.fit_cdmp(DEMO, B, kappa_range=(500.0, 300.0)), ValueError, "fit_cdmp",
     "kappa_range"),
    ("fit-kappa_range-scalar", lambda: sj.fit_cdmp(DEMO, B, kappa_range=300.0), TypeError, "fit_cdmp",
     "kappa_range"),
    ("fit-kappa_range-three", lambda: sj.fit_cdmp(DEMO, B, kappa_range=(1.0, 2.0, 3.0)), ValueError, "fit_cdmp",
     "kappa_range"),
    ("fit-kappa_range-negative", lambda: sj.fit_cdmp(DEMO, B, kappa_range=(-1.0, 2.0)), ValueError, "fit_cdmp",
     "kappa_range"),
    ("fit-ridge-negative", lambda: sj.fit_cdmp(DEMO, B, ridge=-1e-6), ValueError, "fit_cdmp", "ridge"),
    ("fit-cov_reg-str", lambda: sj.fit_cdmp(DEMO, B, cov_reg="1e-8"), TypeError, "fit_cdmp", "cov_reg"),
    # make_basis
    ("basis-n_basis-one", lambda: sj.make_basis(1, 1.0, 0.01, 0.02), ValueError, "make_basis", "n_basis"),
    ("basis-n_basis-float", lambda: sj.make_basis(10.0, 1.0, 0.01, 0.02), TypeError, "make_basis", "n_basis"),
    ("basis-duration-zero", lambda: sj.make_basis(6, 0.0, 0.01, 0.02), ValueError, "make_basis", "duration"),
    ("basis-duration-traced", lambda: jax.jit(lambda d: sj.make_basis(6, d, 0.01, 0.02))(1.0), TypeError,
     "make_basis", "duration"),
    ("basis-dt-negative", lambda: sj.make_basis(6, 1.0, -0.01, 0.02), ValueError, "make_basis", "dt"),
    ("basis-dt-above-duration", lambda: sj.make_basis(6, 1.0, 2.0, 0.02), ValueError, "make_basis", "dt"),
    ("basis-variance-inf", lambda: sj.make_basis(6, 1.0, 0.01, float("inf")), ValueError, "make_basis",
     "variance"),
    ("basis-alpha_nu-zero", lambda: sj.make_basis(6, 1.0, 0.01, 0.02, alpha_nu=0.0), ValueError, "make_basis",
     "alpha_nu"),
    ("basis-tau-str", lambda: sj.make_basis(6, 1.0, 0.01, 0.02, tau="1"), TypeError, "make_basis", "tau"),
    # sample_p
    ("sample_p-key-int", lambda: sj.sample_p(0, TP, STD, "psd", 1), TypeError, "sample_p", "key"),
    ("sample_p-theta_p-not-psd", lambda: sj.sample_p(KEY, NOT_PSD, STD, "psd", 1), ValueError, "sample_p",
     "theta_p"),
    ("sample_p-theta_p-asymmetric", lambda: sj.sample_p(KEY, ASYM, STD, "sym_proj", 1), ValueError, "sample_p",
     "theta_p"),
    ("sample_p-theta_p-nan", lambda: sj.sample_p(KEY, TP.at[0, 0, 0].set(jnp.nan), STD, "psd", 1), ValueError,
     "sample_p", "theta_p"),
    ("sample_p-theta_p-2d", lambda: sj.sample_p(KEY, TP[0], STD, "psd", 1), ValueError, "sample_p", "theta_p"),
    ("sample_p-theta_p-not-square", lambda: sj.sample_p(KEY, TP[:, :, :2], STD, "psd", 1), ValueError, "sample_p",
     "theta_p"),
    ("sample_p-theta_p-int", lambda: sj.sample_p(KEY, TP.astype(jnp.int32), STD, "psd", 1), ValueError,
     "sample_p", "theta_p"),
    ("sample_p-std-shape", lambda: sj.sample_p(KEY, TP, jnp.ones(P + 1), "psd", 1), ValueError, "sample_p", "std"),
    ("sample_p-std-negative", lambda: sj.sample_p(KEY, TP, -STD, "psd", 1), ValueError, "sample_p", "std"),
    ("sample_p-model-unknown", lambda: sj.sample_p(KEY, TP, STD, "wishart", 1), ValueError, "sample_p", "model"),
    ("sample_p-n_time-zero", lambda: sj.sample_p(KEY, TP, STD, "psd", 0), ValueError, "sample_p", "n_time"),
    ("sample_p-n_time-float", lambda: sj.sample_p(KEY, TP, STD, "psd", 1.0), TypeError, "sample_p", "n_time"),
    # pushing_weights
    ("weights-x_goal-2d", lambda: sj.pushing_weights((0.1, 0.2)), ValueError, "pushing_weights", "x_goal"),
    ("weights-x_goal-scalar", lambda: sj.pushing_weights(0.1), ValueError, "pushing_weights", "x_goal"),
    ("weights-x_goal-nan", lambda: sj.pushing_weights((0.1, float("nan"), 0.0)), ValueError, "pushing_weights",
     "x_goal"),
    ("weights-x_goal-str", lambda: sj.pushing_weights("abc"), TypeError, "pushing_weights", "x_goal"),
    ("weights-v_target-dimension", lambda: sj.pushing_weights(GOAL, v_target=(0.0, 0.1)), ValueError,
     "pushing_weights", "v_target"),
    ("weights-v_target-inf", lambda: sj.pushing_weights(GOAL, v_target=(0.0, float("inf"), 0.0)), ValueError,
     "pushing_weights", "v_target"),
    ("weights-w_acc-negative", lambda: sj.pushing_weights(GOAL, w_acc=-1.0), ValueError, "pushing_weights",
     "w_acc"),
    ("weights-w_gain-str", lambda: sj.pushing_weights(GOAL, w_gain="5"), TypeError, "pushing_weights", "w_gain"),
    ("weights-w_ext-inf", lambda: sj.pushing_weights(GOAL, w_ext=float("inf")), ValueError, "pushing_weights",
     "w_ext"),
    ("weights-w_vel-nan", lambda: sj.pushing_weights(GOAL, w_vel=float("nan")), ValueError, "pushing_weights",
     "w_vel"),
    ("weights-w_move-array-negative", lambda: sj.pushing_weights(GOAL, w_move=np.array([1.0, -1.0])), ValueError,
     "pushing_weights", "w_move"),
    ("weights-w_goal-float32-overflow", lambda: sj.pushing_weights(GOAL, w_goal=1e39, dtype=jnp.float32),
     ValueError, "pushing_weights", "w_goal"),
    ("weights-w_obj-negative", lambda: sj.pushing_weights(GOAL, w_obj=-1.0), ValueError, "pushing_weights",
     "w_obj"),
    ("weights-shapes-disagree", lambda: sj.pushing_weights(GOAL, w_acc=np.ones(2), w_vel=np.ones(3)), ValueError,
     "pushing_weights", "w_vel"),
    ("weights-t_window-reversed", lambda: sj.pushing_weights(GOAL, t_window=(5.0, 1.0)), ValueError,
     "pushing_weights", "t_window"),
    ("weights-t_window-nan", lambda: sj.pushing_weights(GOAL, t_window=(float("nan"), 1.0)), ValueError,
     "pushing_weights", "t_window"),
    ("weights-t_window-three", lambda: sj.pushing_weights(GOAL, t_window=(0.0, 1.0, 2.0)), ValueError,
     "pushing_weights", "t_window"),
    ("weights-x_obj_goal-2d", lambda: sj.pushing_weights(GOAL, x_obj_goal=(0.1, 0.2)), ValueError,
     "pushing_weights", "x_obj_goal"),
    ("weights-target-unknown", lambda: sj.pushing_weights(GOAL, target="always"), ValueError, "pushing_weights",
     "target"),
    ("weights-dtype-int", lambda: sj.pushing_weights(GOAL, dtype=jnp.int32), ValueError, "pushing_weights",
     "dtype"),
    # CPI2.ask, CPI2.tell's state and params, update
    ("ask-key-int", lambda: LEARNER.ask(0, LEARNER.init(THETA)), TypeError, "CPI2.ask", "key"),
    ("ask-key-batch", lambda: LEARNER.ask(jax.random.split(KEY), LEARNER.init(THETA)), ValueError, "CPI2.ask",
     "key"),
    ("ask-state-theta", lambda: LEARNER.ask(KEY, THETA), TypeError, "CPI2.ask", "state"),
    ("ask-state-other-learner", lambda: LEARNER.ask(KEY, sj.cpi2(B, 8, 2).init(THETA)), ValueError, "CPI2.ask",
     "state.buffer.theta_x"),
    ("ask-state-batched", lambda: LEARNER.ask(KEY, jax.tree.map(lambda a: jnp.stack([a, a]), LEARNER.init(THETA))),
     ValueError, "CPI2.ask", "state.theta.theta_x"),
    ("tell-params-other", lambda: LEARNER.tell(LEARNER.init(THETA), THETA, jnp.zeros((3, N)), jnp.zeros((3, N)),
                                               jnp.zeros(3)), ValueError, "CPI2.tell", "params.theta_x"),
    ("update-key-int", lambda: _update()(LEARNER.init(THETA2), toy.toy_weights(), 0), TypeError, "update", "key"),
    ("update-state-dict", lambda: _update()({}, toy.toy_weights(), KEY), TypeError, "update", "state"),
    # batched_rollout
    ("batched_rollout-keys-one", lambda: _roll()(_asked(), toy.toy_weights(), KEY), ValueError, "batched_rollout",
     "keys"),
    ("batched_rollout-keys-count", lambda: _roll()(_asked(), toy.toy_weights(), jax.random.split(KEY, 4)),
     ValueError, "batched_rollout", "policy_params"),
    ("batched_rollout-keys-int", lambda: _roll()(_asked(), toy.toy_weights(), np.zeros((3, 2), np.int32)),
     ValueError, "batched_rollout", "keys"),
    # noise
    ("sample_x-key-int", lambda: sj.sample_x(0, (P, M), 0.01), TypeError, "sample_x", "key"),
    ("sample_x-shape-list", lambda: sj.sample_x(KEY, [P, M], 0.01), TypeError, "sample_x", "shape"),
    ("sample_x-xi_x-negative", lambda: sj.sample_x(KEY, (P, M), -0.01), ValueError, "sample_x", "xi_x"),
    ("sample_x-dtype-int", lambda: sj.sample_x(KEY, (P, M), 0.01, jnp.int32), ValueError, "sample_x", "dtype"),
    ("psd_project-vector", lambda: sj.psd_project(jnp.ones(3)), ValueError, "psd_project", "k"),
    ("psd_project-not-square", lambda: sj.psd_project(jnp.ones((3, 2))), ValueError, "psd_project", "k"),
    ("psd_project-int", lambda: sj.psd_project(jnp.eye(3, dtype=jnp.int32)), ValueError, "psd_project", "k"),
    ("psd_project-floor-nan", lambda: sj.psd_project(TP, floor=float("nan")), ValueError, "psd_project", "floor"),
    # costs
    ("stiffness_eigenvalues-not-square", lambda: sj.stiffness_eigenvalues(jnp.ones((2, 3))), ValueError,
     "stiffness_eigenvalues", "k"),
    ("stiffness_eigenvalues-str", lambda: sj.stiffness_eigenvalues("K"), TypeError, "stiffness_eigenvalues", "k"),
    ("path_cost-q-2d", lambda: sj.path_cost(jnp.zeros((2, N)), jnp.zeros(N), 0.0), ValueError, "path_cost", "q"),
    ("path_cost-ctrl-length", lambda: sj.path_cost(jnp.zeros(N), jnp.zeros(N - 1), 0.0), ValueError, "path_cost",
     "ctrl"),
    ("path_cost-phi-vector", lambda: sj.path_cost(jnp.zeros(N), jnp.zeros(N), jnp.zeros(2)), ValueError,
     "path_cost", "phi"),
    ("probabilities-ok-int", lambda: sj.probabilities(jnp.zeros((4, N)), jnp.ones(4, jnp.int32), 10.0), ValueError,
     "probabilities", "ok"),
    ("probabilities-ok-length", lambda: sj.probabilities(jnp.zeros((4, N)), jnp.ones(3, bool), 10.0), ValueError,
     "probabilities", "ok"),
    ("probabilities-s-1d", lambda: sj.probabilities(jnp.zeros(4), jnp.ones(4, bool), 10.0), ValueError,
     "probabilities", "s"),
    ("probabilities-h_lambda-zero", lambda: sj.probabilities(jnp.zeros((4, N)), jnp.ones(4, bool), 0.0), ValueError,
     "probabilities", "h_lambda"),
    # cdmp
    ("desired_position-h-2d", lambda: sj.desired_position(B.h, TX), ValueError, "desired_position", "h"),
    ("desired_position-theta_x-p", lambda: sj.desired_position(B.h[0], jnp.zeros((P + 1, M))), ValueError,
     "desired_position", "theta_x"),
    ("command-k-shape", lambda: sj.command(X0, jnp.eye(2), 10.0, X0, X0), ValueError, "command", "k"),
    ("command-x-shape", lambda: sj.command(X0, jnp.eye(M), 10.0, X0[:2], X0), ValueError, "command", "x"),
    ("command-kappa_v-vector", lambda: sj.command(X0, jnp.eye(M), jnp.ones(M), X0, X0), ValueError, "command",
     "kappa_v"),
    # modulation
    ("solve_lyapunov-not-square", lambda: sj.solve_lyapunov(jnp.ones((3, 2))), ValueError, "solve_lyapunov", "a"),
    ("solve_lyapunov-not-hurwitz", lambda: sj.solve_lyapunov(jnp.eye(3)), ValueError, "solve_lyapunov", "a"),
    ("solve_lyapunov-q-shape", lambda: sj.solve_lyapunov(-jnp.eye(3), jnp.eye(2)), ValueError, "solve_lyapunov",
     "q"),
    ("quadratic_lyapunov-p_hat-shape", lambda: sj.quadratic_lyapunov(jnp.eye(3), jnp.zeros(2)), ValueError,
     "quadratic_lyapunov", "p_hat"),
    ("modulation_matrix-p-shape", lambda: sj.modulation_matrix(SPHERE, jnp.zeros(2)), ValueError,
     "modulation_matrix", "p"),
    ("modulation_matrix-obstacles-dict", lambda: sj.modulation_matrix({"center": 0}, jnp.zeros(3)), TypeError,
     "modulation_matrix", "obstacles"),
    ("optimal_velocity-grad_v-shape", lambda: sj.optimal_velocity(X0, SPHERE, XG, jnp.zeros(2), X0,
                                                                  sj.gamma_params()), ValueError,
     "optimal_velocity", "grad_v"),
    ("optimal_velocity-constraint", lambda: sj.optimal_velocity(X0, SPHERE, XG, X0, X0, sj.gamma_params(),
                                                                constraint="hard"), ValueError,
     "optimal_velocity", "constraint"),
    ("optimal_velocity-params-tuple", lambda: sj.optimal_velocity(X0, SPHERE, XG, X0, X0, (0.5, 1.0, 1.0)),
     TypeError, "optimal_velocity", "params"),
    ("sphere-radius-negative", lambda: sj.sphere(X0, -0.1), ValueError, "sphere", "radius"),
    ("ellipsoid-radii-zero", lambda: sj.ellipsoid(X0, [0.1, 0.0, 0.1]), ValueError, "ellipsoid", "radii"),
    ("gamma_params-gamma1-zero", lambda: sj.gamma_params(gamma1=0.0), ValueError, "gamma_params", "gamma1"),
    ("gamma_params-b-negative", lambda: sj.gamma_params(b=-1.0), ValueError, "gamma_params", "b"),
    ("integrate-n_steps-negative", lambda: sj.integrate(lambda t, p: -p, X0, 0.01, -1), ValueError, "integrate",
     "n_steps"),
    ("integrate-n_steps-float", lambda: sj.integrate(lambda t, p: -p, X0, 0.01, 10.0), TypeError, "integrate",
     "n_steps"),
    ("integrate-dt-zero", lambda: sj.integrate(lambda t, p: -p, X0, 0.0, 10), ValueError, "integrate", "dt"),
    ("integrate-p0-2d", lambda: sj.integrate(lambda t, p: -p, jnp.zeros((2, 3)), 0.01, 10), ValueError,
     "integrate", "p0"),
    # make_basis: its arrays bounded by memory
    ("basis-too-many-steps", lambda: sj.make_basis(10, 1e5, 1e-6, 0.3), ValueError, "make_basis", "dt"),
    ("basis-steps-overflow", lambda: sj.make_basis(10, 1e300, 1e-300, 0.3), ValueError, "make_basis", "dt"),
    # the toy env
    ("toy-dt-zero", lambda: toy.make_env(dt=0.0), ValueError, "toy.make_env", "dt"),
    ("toy-duration-below-dt", lambda: toy.make_env(duration=0.001), ValueError, "toy.make_env", "duration"),
    ("toy-mass-negative", lambda: toy.make_env(mass=-1.0), ValueError, "toy.make_env", "mass"),
    ("toy-n_substeps-zero", lambda: toy.make_env(n_substeps=0), ValueError, "toy.make_env", "n_substeps"),
    ("toy-n_substeps-float", lambda: toy.make_env(n_substeps=1.5), TypeError, "toy.make_env", "n_substeps"),
    ("toy_weights-w_via-negative", lambda: toy.toy_weights(w_via=-1.0), ValueError, "toy_weights", "w_via"),
]


@pytest.mark.parametrize("call,exc,where,name", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_wrong_argument_is_refused_in_one_line(call, exc, where, name):
    with pytest.raises((TypeError, ValueError)) as e:
        call()
    msg = str(e.value)
    assert type(e.value) is exc, (type(e.value), msg)
    assert "\n" not in msg, msg
    assert msg.startswith(where), msg
    assert name in msg and "expected" in msg, msg


def test_case_ids_are_unique():
    ids = [c[0] for c in CASES]
    assert len(ids) == len(set(ids)) and len(ids) >= 40


@pytest.mark.parametrize("call", [
    lambda: sj.hyper(p_factor=0),  # stiffness exploration off (an ablation)
    lambda: sj.hyper(xi_x=0.0, p_factor=0.0),
    lambda: sj.hyper(decay=1.0),
    lambda: sj.hyper(xi_x=np.float32(0.05), h_lambda=np.int64(7)),
    lambda: sj.hyper(xi_x=jnp.array([0.01, 0.02]), p_factor=np.array([0.0, 0.1])),  # a sweep
    lambda: sj.hyper(xi_x=jnp.array([0.01, 0.02]), decay=0.9),  # broadcasts
    lambda: sj.hyper(dtype=np.float32),
    lambda: sj.cpi2(B, np.int64(6), np.int64(3), per_step_noise=np.bool_(True), optimizer=optax.scale(0.5)),
    lambda: sj.cpi2(B, 2, 0),
    lambda: LEARNER.init(THETA, sj.hyper(p_factor=0)),
    lambda: LEARNER.init(THETA._replace(kappa_v=10.0)),
    lambda: sj.make_basis(np.int32(6), np.float32(1.0), 0.01, 0.02),
    lambda: sj.make_basis(6, 1.0, 1.0, 0.02),  # one step
    lambda: sj.fit_cdmp(DEMO[0], B),  # (N, m)
    lambda: sj.fit_cdmp(DEMO, B, kappa_range=(300, 300), kappa_init=0, kappa_v=0, ridge=0, cov_reg=0),
    lambda: sj.sample_p(jax.random.PRNGKey(0), TP, jnp.zeros(P), "sym_proj", 4),
    lambda: sj.sample_p(KEY, TP.at[0].set(jnp.zeros((M, M))), STD, "psd", 1),  # PSD, singular
    lambda: sj.pushing_weights(GOAL, t_window=(0.0, np.inf), w_acc=0.0, w_gain=0, w_obj=2.0),
    lambda: sj.pushing_weights(np.asarray(GOAL), t_window=(1.0, 1.0), x_obj_goal=jnp.zeros(3)),
    lambda: sj.pushing_weights(GOAL, w_acc=np.ones(2), w_vel=np.ones(2), v_target=(0.0, 0.0, 0.0)),
    lambda: toy.make_env(duration=0.01, dt=0.01, n_substeps=np.int64(1)),
    lambda: sj.synthetic_demos(jax.random.PRNGKey(1), np.arange(5) * 0.01, np.zeros(2), [0.1, 0.0], t_start=0,
                               t_move=np.float64(0.05), timing_jitter=0, lateral_std=0, tremor_std=0),
    lambda: LEARNER.ask(jax.random.PRNGKey(0), LEARNER.init(THETA)),
    lambda: _roll()(_asked(), toy.toy_weights(), jax.random.split(KEY, 3)),
    lambda: _roll()(_asked(), toy.toy_weights(), jax.random.key_data(jax.random.split(KEY, 3))),
    lambda: _update()(LEARNER.init(THETA2), toy.toy_weights(), jax.random.PRNGKey(3)),
    lambda: sj.sample_x(KEY, (), 0, np.float32),
    lambda: sj.psd_project(np.eye(2)),
    lambda: sj.stiffness_eigenvalues(TP),
    lambda: sj.path_cost(np.zeros(N, np.float32), np.zeros(N, np.float32), np.float32(1.0)),
    lambda: sj.probabilities(jnp.full((4, N), jnp.inf), jnp.zeros(4, bool), np.int64(3)),
    lambda: sj.command(X0, np.eye(M, dtype=np.int32), 0, X0, X0),
    lambda: sj.solve_lyapunov(np.array([[-1.0, 0.0], [0.0, -2.0]], np.float32), np.eye(2, dtype=np.float32)),
    lambda: sj.modulation_matrix([SPHERE, sj.point_cloud(np.ones((4, 3)), 0.05)], XG, t=1.0),
    lambda: sj.integrate(lambda t, p: -p, X0, 0.01, 0),
    lambda: sj.gamma_params(1e-3, 2, np.float32(0.5)),
    lambda: sj.ellipsoid(X0, [0.1, 0.2, 0.3], power=2.0, margin=0),
])
def test_right_arguments_are_accepted(call):
    call()


def test_traced_arguments_are_checked_by_shape_only():
    """Under jit and vmap the checks see shapes and dtypes, not values, and still refuse wrong shapes."""
    h = jax.jit(lambda x: sj.hyper(xi_x=x, p_factor=x))(jnp.asarray(-1.0))  # a value check needs a value
    assert float(h.xi_x) == -1.0
    hs = jax.tree.map(lambda *a: jnp.stack(a), sj.hyper(0.01), sj.hyper(0.02, p_factor=0))
    thetas = jax.tree.map(lambda a: jnp.stack([a, a]), THETA)
    states = jax.vmap(LEARNER.init)(thetas, hs)
    np.testing.assert_array_equal(states.hyper.p_factor, np.float32([0.02, 0.0]))
    eps = jax.jit(lambda tp: sj.sample_p(KEY, tp, STD, "psd", 1))(NOT_PSD)  # traced: no PSD check
    assert eps.shape == (1, P, M, M)
    with pytest.raises(ValueError, match="theta_p") as e:
        jax.jit(lambda tp: sj.sample_p(KEY, tp, STD, "psd", 1))(TP[:, :2])
    assert "\n" not in str(e.value)
    with pytest.raises(ValueError, match="hyp.decay"):
        jax.vmap(LEARNER.init, in_axes=(0, None))(thetas, _hyp(decay=2.0))  # concrete hyp, traced theta


def test_checks_add_nothing_to_the_jitted_program():
    """sample_p's checks run at trace time: its program is that of the unchecked sampler."""
    checked = jax.make_jaxpr(lambda k, tp, s: sj.sample_p(k, tp, s, "sym_proj", 1))(KEY, TP, STD)
    plain = jax.make_jaxpr(lambda k, tp, s: _sample_p(k, tp, s, "sym_proj", 1))(KEY, TP, STD)
    assert str(checked) == str(plain)
    raw = jax.make_jaxpr(lambda x: CPI2Hyper(x, x, x, x))(jnp.asarray(0.5))
    assert str(jax.make_jaxpr(lambda x: sj.hyper(x, x, x, x))(jnp.asarray(0.5))) == str(raw)


def test_new_checks_add_nothing_to_the_jitted_program():
    """The checks of the per-step maths run at trace time: their programs are those of the bare formulas."""
    k, x = jnp.eye(M), jnp.ones(M)
    assert str(jax.make_jaxpr(sj.command)(X0, k, 10.0, x, x)) == str(
        jax.make_jaxpr(lambda xd_, k_, kv, x_, xd: k_ @ (xd_ - x_) - kv * xd)(X0, k, 10.0, x, x))
    assert str(jax.make_jaxpr(sj.desired_position)(B.h[0], TX)) == str(jax.make_jaxpr(lambda h, t: h @ t)(B.h[0], TX))
    q = jnp.ones(N)
    traced = jax.jit(lambda s, hl: sj.probabilities(s, jnp.ones(4, bool), hl))(jnp.zeros((4, N)), -1.0)
    assert traced.shape == (4, N)  # a traced h_lambda: its shape checked, never its value
    np.testing.assert_array_equal(jax.jit(sj.path_cost)(q, q, 0.0), sj.path_cost(q, q, 0.0))
