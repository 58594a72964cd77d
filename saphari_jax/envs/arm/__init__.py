"""MJX object pushing with a 7-DoF KUKA-LWR-IV+-like arm under Cartesian impedance control.

One module per part, their public names re-exported here:

* `config`: the task's constants (X_START, X_GOAL, R_DES, ...), `ArmConfig`, `arm_indices`;
* `ik`: the pusher's inverse kinematics and the workspace check;
* `model`: the MJCF scene and its edits, the "actuators" controller, the IK start keyframe;
* `env`: `make_env`, the MJX env (both controllers, T_ext estimate and ground truth);
* `native`: `NativeArm`, the "actuators" controller in MuJoCo C, the native backend's simulator;
* `warp`: `WarpArm`, the same model in MuJoCo Warp (the warp backend's simulator).
"""

from saphari_jax.envs.arm.config import (ARM_JOINTS, CONTROLLERS, N_ARM, Q_REST, R_DES, X_GOAL, X_START,
                                         ArmConfig, ArmIndices, arm_indices, enable_precision)
from saphari_jax.envs.arm.ik import reach_check, rot_error, solve_ik
from saphari_jax.envs.arm.model import (ASSET, BOX_ASIDE_XY, asset_path, impedance_controls, mj_model,
                                        native_data)
from saphari_jax.envs.arm.env import ArmObs, ArmState, make_env
from saphari_jax.envs.arm.native import NativeArm

__all__ = [
    # submodules (listed so the API reference documents them)
    "config", "env", "ik", "model", "native", "warp",
    # config
    "ARM_JOINTS", "CONTROLLERS", "N_ARM", "Q_REST", "R_DES", "X_GOAL", "X_START",
    "ArmConfig", "ArmIndices", "arm_indices", "enable_precision",
    # ik
    "reach_check", "rot_error", "solve_ik",
    # model
    "ASSET", "BOX_ASIDE_XY", "asset_path", "impedance_controls", "mj_model", "native_data",
    # env
    "ArmObs", "ArmState", "make_env",
    # native
    "NativeArm",
]
