"""The pushing scene shared by the floating pusher and the arm: table, box and guide fence.

The paper gives neither the box's mass, friction nor size; it says the box is pushed "along
the edge of a table" at a constant 0.1 m/s, that the velocity term must be the primary
part of eq. (22), and that the compliant start (kappa = 400 N/m) "is hardly able to
exert enough force to overcome the inertia of the object and the friction". Two named
scenes:

* "edge" (the default): a box 0.1 m x 0.2 m x 0.2 m (x1, x2, height) of 0.5 kg with friction 0.5
  (about 2.5 N to slide it), guided along the start-goal line by two fences 1 cm beside
  it; two more fences 3 cm beside the pusher keep the pusher in the box's lane. The box is
  taller than any explored pusher path can clear, the pusher cannot pass beside it, and it
  stands on the table, so a learner cannot bypass the box; it can only push it. The numbers are chosen by measurement
  (benchmarks/probe_scene.py, README "The pushing scene").
* "cube": a 0.1 m cube of 2 kg with friction 0.8 (about 15.7 N) on an open table, the
  scene this project used before. Its friction load makes the w_ext term outweigh the
  velocity term about 3 to 1, and learners lift the pusher over the box.

Masses, sizes and frictions are written into the `MjSpec` before it compiles, so MuJoCo's
derived constants (`body_invweight0`, `dof_invweight0`, `body_subtreemass`) match them.

Collision bits: table 1/3 (box and, in the edge scene, the pusher: it cannot pass under
the box); box 1/7 (table, pusher, its fences); pusher spheres 2/0; the
box's fences 4/0 (the box only), the pusher's fences 8/2 (the pusher only). The fences are
planes (cheap pairs in MJX: plane-box, plane-sphere).
"""

from __future__ import annotations

import dataclasses
import functools

import mujoco
import numpy as np

from saphari_jax import config
from saphari_jax.config import setting


@dataclasses.dataclass(frozen=True)
class Scene:
    """One pushing scene (all lengths in m)."""

    box_half: tuple  # (3,) m, half sizes of the box along x1, x2, x3
    box_mass: float  # kg
    box_friction: float  # sliding friction of box-table, pusher-box, box-fence
    fence: bool  # two guide fences along x2 beside the box and the pusher

    @property
    def sliding_force(self) -> float:
        """N, mu m g: the force that slides the box on the table."""
        return self.box_friction * self.box_mass * 9.81


SCENES = {
    "edge": Scene(box_half=(0.05, 0.10, 0.10), box_mass=0.5, box_friction=0.5, fence=True),
    "cube": Scene(box_half=(0.05, 0.05, 0.05), box_mass=2.0, box_friction=0.8, fence=False),
}
SOLVERS = {"newton": mujoco.mjtSolver.mjSOL_NEWTON, "cg": mujoco.mjtSolver.mjSOL_CG}
CONES = {"elliptic": mujoco.mjtCone.mjCONE_ELLIPTIC, "pyramidal": mujoco.mjtCone.mjCONE_PYRAMIDAL}
PRECISIONS = ("float32", "float64")
FENCE_GAP = 0.01  # m, clearance between the box's fences and its sides
# m, clearance between the pusher's fences and its sides: the box fills its channel, and the
# 3 cm left beside it are narrower than the pusher's 4 cm spheres, so the pusher cannot pass
PUSHER_FENCE_GAP = 0.03
PUSHER_HALF_WIDTH = 0.05  # m, the two 2 cm spheres 6 cm apart along x1
BOX_GAP = 0.05  # m, box near face ahead of the pusher's front at the start
PUSHER_RADIUS = 0.02  # m


def box_ahead(scene: Scene) -> float:
    """m, box centre ahead of the pusher point (x2) when the pusher touches it."""
    return PUSHER_RADIUS + scene.box_half[1]


def box_start(scene: Scene, x_start: np.ndarray, x_goal: np.ndarray, box_z: float) -> np.ndarray:
    """(3,) m, the resting box centre at the start: on the start-goal line, BOX_GAP ahead of the
    pusher's front in x2 (the "cube" scene: straight ahead in x2, as it always stood)."""
    ahead = PUSHER_RADIUS + BOX_GAP + scene.box_half[1]  # m, in x2
    u = channel_direction(x_start, x_goal) if scene.fence else np.array([0.0, 1.0, 0.0])
    p = np.asarray(x_start, float) + ahead / u[1] * u
    p[2] = box_z
    return p


@functools.lru_cache(maxsize=64)
def resting_height(box_half: tuple, box_mass: float, box_friction: float, timestep: float,
                   solver: str = "Newton", iterations: int = 4, ls_iterations: int = 8,
                   tolerance: float = 1e-6, cone: str = "elliptic") -> float:
    """m, the box centre's height at rest on the table's soft contact (simulated in MuJoCo C).

    The box starts there, so nothing drops at t = 0. Same solref/solimp, timestep and solver
    as the scene (the depth depends on all of them).
    """
    xml = f"""<mujoco><option timestep="{timestep}" solver="{solver}" iterations="{iterations}"
        ls_iterations="{ls_iterations}" tolerance="{tolerance}" cone="{cone}"/>
      <default><geom solref="0.02 1" solimp="0.9 0.95 0.001"/></default>
      <worldbody><geom type="plane" size="1 1 0.1" friction="{box_friction} 0.005 0.0001"/>
        <body pos="0 0 {box_half[2]}"><freejoint/>
          <geom type="box" size="{box_half[0]} {box_half[1]} {box_half[2]}" mass="{box_mass}"
                friction="{box_friction} 0.005 0.0001"/></body></worldbody></mujoco>"""
    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    for _ in range(int(round(2.0 / timestep))):
        mujoco.mj_step(m, d)
    return float(d.qpos[2])


def apply(spec: mujoco.MjSpec, scene: Scene, box_pos: np.ndarray, box_mass: float,
          box_friction: float, x_start: np.ndarray, x_goal: np.ndarray) -> None:
    """Edits a scene spec holding geoms "table", "box", "pusher", "pusher_b" (and body "box").

    Sets the box size, pose, mass (inertia from the geom) and every friction; if the scene
    has fences, adds them parallel to the horizontal start-goal line through x_start (the
    paper's goal lies 3.7 cm aside in x1 over the 43.8 cm push), FENCE_GAP beside the
    wider of the box and the pusher.
    """
    spec.body("box").pos = np.asarray(box_pos, float)
    box = spec.geom("box")
    box.size = np.asarray(scene.box_half, float)
    box.mass = float(box_mass)
    box.contype, box.conaffinity = 1, 7
    for name in ("box", "table", "pusher", "pusher_b"):  # MuJoCo takes the larger friction
        g = spec.geom(name)
        g.friction = [box_friction, g.friction[1], g.friction[2]]
    if scene.fence:  # the pusher stands on the table too: it cannot pass under the box
        spec.geom("table").conaffinity = 3
    if not scene.fence:
        return
    u = (np.asarray(x_goal, float) - np.asarray(x_start, float))[:2]
    u = u / np.linalg.norm(u)
    n = np.array([-u[1], u[0]])  # horizontal normal of the line, towards -x1 for u ~ +x2
    box_reach = abs(n[0]) * scene.box_half[0] + abs(n[1]) * scene.box_half[1]  # box half-width across the line
    pusher_reach = abs(n[0]) * (PUSHER_HALF_WIDTH - PUSHER_RADIUS) + PUSHER_RADIUS
    height = 2.0 * scene.box_half[2]
    mid = np.asarray(x_start, float)[:2] + 0.25 * u
    # (name, half-width of the channel, contype, conaffinity): the box's fences meet the box only,
    # the pusher's only the pusher (box conaffinity has bit 4, pusher contype is 2)
    for kind, half, ct, ca in (("box", box_reach + FENCE_GAP, 4, 0), ("pusher", pusher_reach + PUSHER_FENCE_GAP, 8, 2)):
        for side_name, side in (("left", 1.0), ("right", -1.0)):
            pos = mid + side * half * n
            normal = -side * n  # pointing into the channel
            spec.worldbody.add_geom(
                name=f"fence_{kind}_{side_name}", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[height / 2, 0.35, 0.01],
                pos=[pos[0], pos[1], height / 2], zaxis=[normal[0], normal[1], 0.0], contype=ct, conaffinity=ca,
                friction=[box_friction, 0.005, 0.0001], rgba=[0.5, 0.5, 0.5, 0.3])


def set_options(spec: mujoco.MjSpec, config) -> None:
    """Physics step and solver of an env config (timestep, solver, iterations, ls_iterations, tolerance, cone)."""
    opt = spec.option
    opt.timestep = config.timestep
    opt.solver = SOLVERS[config.solver]
    opt.iterations = config.iterations
    opt.ls_iterations = config.ls_iterations
    opt.tolerance = config.tolerance
    opt.cone = CONES[config.cone]


def channel_direction(x_start, x_goal) -> np.ndarray:
    """(3,) unit horizontal direction of the start-goal line (the fences' and the push's)."""
    u = np.asarray(x_goal, float) - np.asarray(x_start, float)
    u[2] = 0.0
    return u / np.linalg.norm(u)



def _is_upright(m: mujoco.MjModel) -> bool:
    try:
        m.joint("box_yaw")
    except KeyError:
        return False
    return True


def box_centre_map(m: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray]:
    """(idx, offset), each (3,): the box centre is offset + qpos[idx] (m), for either box joint.

    The free joint's qpos holds the centre itself; the upright box's three slides hold its
    displacement from the body position.
    """
    if _is_upright(m):
        idx = [int(m.jnt_qposadr[m.joint(f"box_x{i}").id]) for i in (1, 2, 3)]
        return np.array(idx), np.array(m.body_pos[m.body("box").id], np.float64)
    a = int(m.jnt_qposadr[m.joint("box").id])
    return np.arange(a, a + 3), np.zeros(3)


def box_pose(m: mujoco.MjModel, qpos: np.ndarray) -> tuple[np.ndarray, float]:
    """Box centre (3,) m and yaw (rad) from one qpos (nq,), for either box joint."""
    qpos = np.asarray(qpos)
    idx, offset = box_centre_map(m)
    if _is_upright(m):
        return offset + qpos[idx], float(qpos[m.jnt_qposadr[m.joint("box_yaw").id]])
    w, x, y, z = qpos[idx[0] + 3:idx[0] + 7]  # free joint: the quaternion follows the centre
    return qpos[idx], float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


def box_centres(m: mujoco.MjModel, states: np.ndarray, n_sub: int) -> np.ndarray:
    """(B, N, 3) m: the box centre at the end of each control step, from recorded states."""
    idx, offset = box_centre_map(m)
    return offset + states[:, n_sub - 1::n_sub, 1 + idx]  # state columns: time, then qpos


@dataclasses.dataclass(frozen=True)
class SceneFields:
    """The fields every env config of the pushing scene shares (`PushingConfig`, `ArmConfig`):
    scene, box, rates and solver, each declared once with its unit and range (`saphari_jax.config`)."""

    scene: str = setting("edge", "edge (a box guided along a fenced table edge) or cube (the open-table "
                         "2 kg cube, for comparison); README, 'The pushing scene'", choices=tuple(SCENES))
    box_mass: float | None = setting(None, "box mass; none: the scene's (edge 0.5, cube 2.0)", unit="kg", lo=0,
                                     hi=50, lo_open=True, optional=True, flag=False)
    box_friction: float | None = setting(None, "sliding friction of box-table, pusher-box and box-fence; none: "
                                         "the scene's", lo=0, hi=2, lo_open=True, optional=True, flag=False)
    kappa_v: float = setting(40.0, "default damping for policies (not used by step)", unit="N s/m", lo=0, hi=1000,
                             flag=False)
    dt: float = setting(0.01, "control period (100 Hz)", unit="s", lo=0, hi=0.1, lo_open=True, flag=False)
    n_substeps: int = setting(5, "physics steps per control step (5 -> 2 ms, 500 Hz)", kind="int", lo=1, hi=100,
                              flag=False)
    duration: float = setting(10.0, "length of each rollout", unit="s", lo=0, hi=100,
                              lo_open=True)
    solver: str = setting("newton", "constraint solver", choices=tuple(SOLVERS), flag=False)
    iterations: int = setting(4, "constraint solver iterations", kind="int", lo=1, hi=100, flag=False)
    ls_iterations: int = setting(8, "line-search iterations", kind="int", lo=1, hi=100, flag=False)
    tolerance: float = setting(1e-6, "solver early-exit tolerance", lo=0, hi=1, hi_open=True, flag=False)
    cone: str = setting("elliptic", "friction cone", choices=tuple(CONES), flag=False)
    precision: str = setting("float64", "number precision of the MJX physics (the native backend always "
                             "uses float64)", choices=PRECISIONS)
    bound: float = setting(5.0, "|x| beyond this counts as diverged", unit="m", lo=0, hi=100, lo_open=True,
                           flag=False)

    @property
    def n_steps(self) -> int:
        return int(round(self.duration / self.dt))

    @property
    def timestep(self) -> float:
        return self.dt / self.n_substeps  # s, physics step

    def validate(self):
        """Raises `config.InputError` (a ValueError) naming the first field out of its allowed range."""
        prefix = f"{type(self).__name__}."
        config.check(self, prefix)
        if self.n_steps < 1:
            config.refuse("duration", self.duration, "at least one control period dt", prefix)
        return self

    @property
    def scene_spec(self) -> Scene:
        """The named scene with the config's box mass and friction where given."""
        s = SCENES[self.scene]
        return dataclasses.replace(s, box_mass=s.box_mass if self.box_mass is None else self.box_mass,
                                   box_friction=s.box_friction if self.box_friction is None else self.box_friction)

    @property
    def box_z(self) -> float:
        """m, the box centre's resting height (its start)."""
        s = self.scene_spec
        return resting_height(tuple(s.box_half), float(s.box_mass), float(s.box_friction), self.timestep,
                              self.solver.capitalize() if self.solver == "newton" else self.solver.upper(),
                              self.iterations, self.ls_iterations, self.tolerance, self.cone)

    @property
    def box_ahead(self) -> float:
        """m, box centre ahead of the pusher point (x2) when touching."""
        return box_ahead(self.scene_spec)
