"""`PushingConfig`, the pushing env's config, and the paper's start and goal (no MJX import:
the command line builds its physics flags from these declarations)."""

import dataclasses
from typing import ClassVar

import numpy as np

from saphari_jax.config import setting
from saphari_jax.envs import scene as scenes
from saphari_jax.envs.variability import STICK_SLIP, VariabilityFields  # noqa: F401 (public name here too)

X_START = np.array([-0.5459, -0.0144, 0.0501])  # m, x_t0 of the paper
X_GOAL = np.array([-0.5087, 0.4232, 0.0501])  # m, x_tN of the paper

_BOX_JOINTS = ("free", "upright")


@dataclasses.dataclass(frozen=True)
class PushingConfig(VariabilityFields, scenes.SceneFields):
    """Scene, rates and solver of the pushing task (`envs.scene.SceneFields`), the pusher's mass, the
    box's joint and the scene's per-rollout variability (`envs.variability`)."""

    # the native backend's simulator of this task, "module:class" (`saphari_jax.engine.native.make_simulator`)
    native_simulator: ClassVar[str] = "saphari_jax.envs.pushing_native:NativePushing"
    warp_simulator: ClassVar[str] = "saphari_jax.envs.pushing_warp:WarpPushing"  # MuJoCo Warp (GPU)
    pusher_mass: float = setting(1.0, "apparent end-effector mass", unit="kg", lo=0, hi=50, lo_open=True,
                                 flag=False)
    box_joint: str = setting("free", "the pusher's box: free (a box that can slide, turn and tip on the table) or "
                             "upright (it cannot tip and stands on one small foot: faster physics; README, "
                             "'Upright box')",
                             choices=_BOX_JOINTS)
    friction_drop: float = setting(0.0, "stick-slip: the box's sliding friction lies this fraction below its static "
                                   "friction once it slides faster than physics.slip_speed (0: one coefficient, as "
                                   "MuJoCo's)",
                                   lo=0, hi=0.9)
    slip_speed: float = setting(0.005, "box speed along x2 over which the friction falls from static to sliding",
                                unit="m/s", lo=0, hi=1, lo_open=True, flag=False)

    def validate(self):
        """`SceneFields.validate`, then the variability's ranges (`VariabilityFields.check_variability`)."""
        super().validate()
        self.check_variability(f"{type(self).__name__}.")
        return self

    @property
    def friction_drop_force(self) -> float:
        """N, static minus sliding friction force of the box on the table (its weight as the normal load)."""
        s = self.scene_spec
        return self.friction_drop * s.box_friction * s.box_mass * 9.81
