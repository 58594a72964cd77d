"""saphari_jax: DS modulation, correlated DMPs and C-PI2 in JAX + MuJoCo MJX.

The functional API, re-exported here; see each function's docstring for shapes and units.
Layers: the maths (`basis`, `cdmp`, `noise`, `cpi2`, `costs`, `modulation`, `demos`, with the
protocols in `types`), the `engine` (rollouts, the learning loop, learners side by side,
checkpoints, the native MuJoCo C backend) and the tasks (`envs`). The maths and the engine's
rollout and learning loop are pure JAX; `envs` and `engine.native` load when first used, so
`import saphari_jax` imports neither MuJoCo nor MJX.
"""

import importlib

from saphari_jax import _start

# Ctrl-C while the command line's imports load ends it in one line (`saphari_jax._start`)
if _start.command_line_starting():
    _start.exit_interrupted_while_starting(True)

from saphari_jax.basis import Basis, canonical_phase, make_basis, phase_to_time
from saphari_jax.cdmp import (CDMPParams, cdmp_policy, command, command_eq6, desired_path,
                              desired_position, stiffness, validate_params)
from saphari_jax.costs import (PushingWeights, path_cost, pushing_cost, pushing_weights,
                               stiffness_eigenvalues)
from saphari_jax.cpi2 import (CPI2, CPI2Hyper, CPI2Info, CPI2State, cpi2, hyper, probabilities,
                              temporal_weights, validate_hyper)
from saphari_jax.demos import fit_cdmp, min_jerk, synthetic_demos
from saphari_jax import basis, cdmp, config, costs, demos, engine, modulation, noise, types
from saphari_jax.modulation import (Obstacle, PointCloud, ellipsoid, gamma_params, integrate,
                                    modulated_velocity, modulation_matrix, optimal_velocity,
                                    point_cloud, quadratic_lyapunov, solve_lyapunov, sphere)
from saphari_jax.engine.learn import UpdateInfo, make_update, policy_cost
from saphari_jax.noise import NOISE_MODELS, psd_project, sample_p, sample_x
from saphari_jax.engine.rollout import (Action, Cost, Env, Obs, Policy, RolloutResult, Trace,
                                 batched_rollout, rollout)

cpi2_module = importlib.import_module("saphari_jax.cpi2")  # the module (`cpi2` is the learner)
_LAZY = ("envs",)  # submodules that import MuJoCo


def __getattr__(name):
    if name in _LAZY:
        return importlib.import_module(f"saphari_jax.{name}")
    raise AttributeError(f"module 'saphari_jax' has no attribute {name!r}")


__all__ = [
    # submodules (one idea each; listed so the API reference documents them)
    "basis", "cdmp", "config", "costs", "demos", "engine", "envs", "noise", "types",
    "modulation",
    # the functional API
    "Obstacle", "PointCloud", "ellipsoid", "gamma_params", "integrate",
    "modulated_velocity", "modulation_matrix", "optimal_velocity", "point_cloud",
    "quadratic_lyapunov", "solve_lyapunov", "sphere",
    "Action", "Basis", "CDMPParams", "CPI2", "CPI2Hyper", "CPI2Info", "CPI2State", "Cost", "Env",
    "NOISE_MODELS", "Obs", "Policy", "PushingWeights", "RolloutResult", "Trace", "UpdateInfo",
    "batched_rollout", "canonical_phase", "cdmp_policy", "command", "command_eq6", "cpi2",
    "desired_path", "desired_position", "fit_cdmp", "hyper", "make_basis", "make_update",
    "min_jerk", "path_cost", "phase_to_time", "policy_cost", "probabilities", "psd_project",
    "pushing_cost", "pushing_weights", "rollout", "sample_p", "sample_x", "stiffness",
    "stiffness_eigenvalues", "synthetic_demos", "temporal_weights", "validate_hyper",
    "validate_params",
]
