"""`saphari-jax render`: videos of the push, the noise-free initial and learned CDMP of one random seed.

Both policies are stepped in MuJoCo C by the native simulator (`saphari_jax.engine.native`,
float64, the run's physics config), which records the full physics state after every
physics step. A second Python process then sets each video frame's state (`mj_setState`),
renders the two policies side by side offscreen with `mujoco.Renderer` from one fixed
camera, writes the labels, the time, the pusher's x2 velocity and the box's travel onto the
frames (Pillow), and encodes an H.264 MP4 with PyAV.

The second process exists because MuJoCo binds its OpenGL backend when `mujoco` is first
imported (from MUJOCO_GL), and a run has imported it long before: the new process is
started with MUJOCO_GL=egl where the variable is unset, then osmesa, then glfw where a
display is set, until one makes a context. Where none does, `RenderUnavailable` says so
in one line, and a failing driver cannot take the run down with it.

The arm with the "projected" controller (MJX only) is rendered with its "actuators"
controller, the same impedance run by MuJoCo's actuators (`saphari_jax.envs.arm.model`),
and the video says so. A run on the MJX backend is replayed in MuJoCo C float64: the box
may end up to `experiments.pushing_task.BOX_TOL` from where the run's physics left it.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

VIDEO = "push.mp4"  # the first seed's video in a push run's folder
OUTPUTS = ("push*.mp4",)  # what rendering writes into a push run's folder (glob patterns)
FPS = 25  # frames per second requested (the nearest whole number of control steps per frame)
WIDTH, HEIGHT = 640, 360  # px, one view
HOLD_S = 1.0  # s, the last frame is held this long
TIMEOUT_S = 600  # s, the render process is stopped after this long
BACKENDS = ("egl", "osmesa", "glfw")  # MUJOCO_GL values tried in turn where MUJOCO_GL is unset
NO_GL_EXIT = 3  # exit code of the render process that could make no OpenGL context
LABELS = ("initial (demonstration)", "learned")
# what a frame costs on a CPU (Mesa's llvmpipe): MuJoCo's default 4096 px shadow map and 4x
# multisampling take 3-5x the time of these
SHADOW_SIZE = 512  # px, shadow map
MULTISAMPLES = 0  # multisampling of the offscreen buffer (anti-aliasing)
SLICES, STACKS = 16, 10  # facets of spheres and capsules (MuJoCo's 28, 16: the arm's links cost 1.5x)


class RenderUnavailable(RuntimeError):
    """No video was made: no OpenGL context, no video encoder, or the render process failed. One line,
    for the user."""


@dataclasses.dataclass(frozen=True)
class Camera:
    """A fixed free camera (`mujoco.MjvCamera`): lookat (3,) m, distance m, azimuth and elevation deg."""

    lookat: tuple
    distance: float
    azimuth: float
    elevation: float


def camera_for(cfg) -> Camera:
    """The camera of `cfg`'s robot: the pusher's start and the box's goal in view, seen from above
    the channel's side (pusher: the push runs left to right; arm: from across the table, the arm behind)."""
    from experiments.pushing_task import make_weights, start_goal

    x0, _ = start_goal(cfg)
    box_goal = np.asarray(make_weights(cfg, None).x_obj_goal, float)
    span = float(np.linalg.norm(box_goal[:2] - x0[:2])) + 0.25  # m, the path plus the box and the pusher
    look = np.array([*(0.5 * (x0[:2] + box_goal[:2])), 0.05])
    if cfg.robot == "arm":
        return Camera(tuple(look + np.array([0.05, 0.0, 0.1])), 1.55 * span, -15.0, -30.0)
    return Camera(tuple(look), span, 145.0, -40.0)


def video_name(seed: int | None = None) -> str:
    """push.mp4 (seed None), else push_seed<N>.mp4, as the per-seed figures are named."""
    return VIDEO if seed is None else f"push_seed{seed}.mp4"


def _one(theta, i: int | None):
    """Learner i's parameters of batched `theta`, as NumPy (i None: `theta` is one learner's)."""
    from saphari_jax.cdmp import CDMPParams

    pick = (lambda a: np.asarray(a)) if i is None else (lambda a: np.asarray(a)[i])
    return CDMPParams(pick(theta.theta_x), pick(theta.theta_p), pick(theta.kappa_v))


def render_physics(cfg):
    """(env config the video runs, note or None): the arm's "projected" controller becomes "actuators"."""
    pcfg = cfg.physics_config()
    if cfg.robot == "arm" and getattr(pcfg, "controller", "actuators") != "actuators":
        return (dataclasses.replace(pcfg, controller="actuators").validate(),
                "arm shown with its 'actuators' controller (MuJoCo C)")
    return pcfg, None


def simulate(cfg, thetas, nthread: int | None = None) -> dict:
    """Steps noise-free CDMPs in MuJoCo C; `thetas`: a list of B one-learner `CDMPParams`.

    Returns {"model": the simulated `MjModel`, "state0" (nstate,), "states" (B, N n_sub, nstate)
    (row j: after physics step j + 1), "x" (B, N + 1, 3) m and "xd" (B, N + 1, 3) m/s of the
    pusher per control step,
    "n_sub", "dt", "note"}.
    """
    import jax
    import jax.numpy as jnp

    from saphari_jax.basis import make_basis
    from saphari_jax.cdmp import desired_path
    from saphari_jax.engine.native import make_simulator

    pcfg, note = render_physics(cfg)
    basis = make_basis(cfg.n_basis, pcfg.duration, pcfg.dt, cfg.basis_variance)
    sim = make_simulator(pcfg, nthread or min(len(thetas), os.cpu_count() or 1))
    x_d, k, kv = [], [], []
    for th in thetas:
        th = jax.tree.map(lambda a: jnp.asarray(a, basis.h.dtype), th)
        xd_i, k_i = desired_path(basis, th)
        x_d.append(xd_i)
        k.append(k_i)
        kv.append(jnp.broadcast_to(th.kappa_v, xd_i.shape[:1]))
    x_d, k, kv = jnp.stack(x_d), jnp.stack(k), jnp.stack(kv)
    ctrl = jax.vmap(jax.vmap(sim.controls))(x_d, k, kv)
    states, sens = sim.simulate(np.asarray(ctrl))
    states = np.array(states)  # the simulator reuses its buffer
    sched = argparse.Namespace(x_d=np.asarray(x_d), k=np.asarray(k), kappa_v=np.asarray(kv))
    obs = sim.observations(states, sens, sched)
    return {"model": sim.model, "state0": np.array(sim.state0), "states": states,
            "x": np.asarray(obs["x"], np.float64), "xd": np.asarray(obs["xd"], np.float64),
            "n_sub": sim.n_sub, "dt": pcfg.dt, "note": note}


def _box_centre(model, states: np.ndarray) -> np.ndarray:
    """(..., 3) m: the box centre of full physics states (..., nstate)."""
    from saphari_jax.envs.pushing import box_centre_map

    idx, offset = box_centre_map(model)
    return offset + states[..., 1 + idx]  # state columns: time, then qpos


def _target(cfg, t: np.ndarray, x2: np.ndarray) -> np.ndarray:
    """(B, F) m/s: eq. (24)'s target x2 speed at each frame, NaN where it sets none."""
    from experiments.pushing_task import start_goal, target_window

    if cfg.target == "window":
        lo, hi = target_window(cfg)
        on = np.broadcast_to((t >= lo) & (t <= hi), x2.shape)
    else:  # short_of_goal: while the pusher is short of the goal along x2
        on = x2 < start_goal(cfg)[1][1]
    return np.where(on, cfg.v_target, np.nan)


def render_rollouts(cfg, theta_init, theta_learned, path: str, seed: int | None = None,
                    rollouts: int | None = None, fps: float = FPS, width: int = WIDTH, height: int = HEIGHT,
                    hold_s: float = HOLD_S, timeout_s: float = TIMEOUT_S) -> dict:
    """Writes an MP4 of the initial and learned policy of one learner, side by side.

    Args:
      cfg: the run's `experiments.push.PushConfig` (robot, physics, basis, target).
      theta_init, theta_learned: one learner's `CDMPParams` each: theta_x (p, 3) m,
        theta_p (p, 3, 3) N/m, kappa_v () N s/m.
      path: the MP4 written.
      seed, rollouts: shown in the labels where given (random seed; rollouts learned from).
      fps: frames per second requested; each frame advances a whole number of control
        steps, so the video runs at 1 / (stride dt) (25 at dt = 10 ms).
      width, height: px of one view (even numbers; the video is 2 width x height).
      hold_s: s the last frame is held.

    Returns:
      {"path", "frames", "fps", "size" [w, h] px, "video_s", "simulate_s", "render_s" (wall s),
      "render_cpu_s" (CPU s of the render process), "backend" (the MUJOCO_GL used),
      "box_travel_m" [initial, learned] (x2 travel of the box centre), "note" (or None)}.

    Raises:
      RenderUnavailable: no OpenGL context or no encoder here (one line).
    """
    _check_encoder()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    t0 = time.perf_counter()
    sim = simulate(cfg, [_one(theta_init, None), _one(theta_learned, None)])
    t_sim = time.perf_counter() - t0
    n_sub, dt = sim["n_sub"], sim["dt"]
    n = sim["xd"].shape[1] - 1
    stride = max(1, int(round(1.0 / (fps * dt))))
    steps = np.arange(0, n + 1, stride)  # control steps shown
    rows = np.maximum(steps * n_sub - 1, 0)
    frames = sim["states"][:, rows]  # (2, F, nstate)
    frames[:, steps == 0] = sim["state0"]
    t = steps * dt
    v2 = sim["xd"][:, steps, 1]  # (2, F) m/s
    box = _box_centre(sim["model"], frames)
    travel = box[..., 1] - box[:, :1, 1]  # (2, F) m along x2
    target = _target(cfg, t, sim["x"][:, steps, 1])
    labels = list(LABELS)
    if rollouts is not None:
        labels[1] = f"learned ({rollouts} rollouts)"
    header = (f"seed {seed}  |  " if seed is not None else "") + f"{cfg.robot}  |  MuJoCo C"
    if sim["note"]:
        header += f"  |  {sim['note']}"
    cam = camera_for(cfg)
    markers = _markers(cfg)
    job = {"width": int(width) // 2 * 2, "height": int(height) // 2 * 2, "fps": 1.0 / (stride * dt),
           "hold_frames": int(round(hold_s / (stride * dt))), "labels": labels, "header": header,
           "camera": dataclasses.asdict(cam), "markers": markers, "path": os.path.abspath(path)}
    arrays = {"frames": frames, "t": t, "v2": v2, "travel": travel, "target": target}
    t1, c1 = time.perf_counter(), _children_cpu()
    backend = _run_worker(sim["model"], job, arrays, timeout_s)
    t_render, c_render = time.perf_counter() - t1, _children_cpu() - c1
    return {"path": path, "frames": int(len(steps) + job["hold_frames"]), "fps": job["fps"],
            "size": [2 * job["width"], job["height"]], "video_s": float((len(steps) + job["hold_frames"]) / job["fps"]),
            "simulate_s": t_sim, "render_s": t_render, "render_cpu_s": c_render, "backend": backend,
            "box_travel_m": [float(travel[0, -1]), float(travel[1, -1])], "note": sim["note"]}


def _children_cpu() -> float:
    import resource

    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _markers(cfg) -> list[dict]:
    """Flat discs on the table: the pusher's start (grey) and goal (green), the box's goal (faint blue);
    "legend": the name and the colour (RGB 0-255) the frame's legend shows."""
    from experiments.pushing_task import make_weights, start_goal

    x0, xg = start_goal(cfg)
    box_goal = np.asarray(make_weights(cfg, None).x_obj_goal, float)

    def disc(p, r, rgba, name, rgb):
        return {"pos": [float(p[0]), float(p[1]), 0.001], "size": [r, 0.001, 0.0], "rgba": rgba,
                "legend": [name, rgb]}

    return [disc(x0, 0.025, [0.35, 0.35, 0.35, 0.8], "start", [150, 150, 150]),
            disc(xg, 0.025, [0.1, 0.7, 0.2, 0.9], "goal", [60, 220, 80]),
            disc(box_goal, 0.06, [0.2, 0.4, 0.8, 0.25], "box goal", [120, 150, 210])]


def _check_encoder() -> None:
    import importlib.util

    if importlib.util.find_spec("av") is None:
        raise RenderUnavailable("no video: PyAV is not installed (pip install av)")


def _run_worker(model, job: dict, arrays: dict, timeout_s: float) -> str:
    """Renders and encodes in a new Python process; returns the MUJOCO_GL it used."""
    import mujoco

    user = os.environ.get("MUJOCO_GL")
    backends = [user] if user else [b for b in BACKENDS
                                    if b != "glfw" or os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")]
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    failures = []
    with tempfile.TemporaryDirectory(prefix="saphari_render_") as tmp:
        mujoco.mj_saveModel(model, os.path.join(tmp, "model.mjb"), None)
        np.savez(os.path.join(tmp, "arrays.npz"), **arrays)
        with open(os.path.join(tmp, "job.json"), "w") as f:
            json.dump(job, f)
        for backend in backends:
            env = {**os.environ, "MUJOCO_GL": backend,
                   "PYTHONPATH": os.pathsep.join([root] + [p for p in [os.environ.get("PYTHONPATH")] if p])}
            if not user:  # PyOpenGL's platform follows the backend tried (the user's own setting stays)
                env.pop("PYOPENGL_PLATFORM", None)
                if backend in ("egl", "osmesa"):
                    env["PYOPENGL_PLATFORM"] = backend
            try:
                p = subprocess.run([sys.executable, "-m", "experiments.render", "--worker", tmp], env=env,
                                   capture_output=True, text=True, timeout=timeout_s)
            except subprocess.TimeoutExpired:
                raise RenderUnavailable(f"no video: the render process took over {timeout_s:.0f} s and was "
                                        "stopped") from None
            if p.returncode == 0:
                return backend
            last = _last_line(p.stderr) or f"exit code {p.returncode}"
            if p.returncode == NO_GL_EXIT or not os.path.exists(os.path.join(tmp, "gl_ok")):
                failures.append(f"MUJOCO_GL={backend}: {last}")
                continue
            raise RenderUnavailable(f"no video: the render process failed (MUJOCO_GL={backend}: {last})")
    raise RenderUnavailable("no video: no OpenGL context could be made (" + "; ".join(failures) + ")")


def _last_line(text: str, limit: int = 160) -> str:
    lines = [ln.strip() for ln in (text or "").splitlines() if ln.strip()]
    s = lines[-1] if lines else ""
    return s if len(s) <= limit else s[:limit - 3] + "..."


def _worker(tmp: str) -> int:
    """The render process: frames of arrays.npz through `mujoco.Renderer` into the MP4 of job.json."""
    try:
        import mujoco

        with open(os.path.join(tmp, "job.json")) as f:
            job = json.load(f)
        m = mujoco.MjModel.from_binary_path(os.path.join(tmp, "model.mjb"))
        w, h = job["width"], job["height"]
        m.vis.global_.offwidth = max(m.vis.global_.offwidth, w)
        m.vis.global_.offheight = max(m.vis.global_.offheight, h)
        _scene_look(m, job)
        renderer = mujoco.Renderer(m, h, w)
    except Exception as e:  # no OpenGL context (import, EGL, OSMesa or GLFW errors)
        print(f"{type(e).__name__}: {' '.join(str(e).split())}", file=sys.stderr)
        return NO_GL_EXIT
    open(os.path.join(tmp, "gl_ok"), "w").close()
    with renderer:
        _encode(m, renderer, job, dict(np.load(os.path.join(tmp, "arrays.npz"))))
    return 0


def _scene_look(m, job: dict) -> None:
    """Render-only edits of the model: a small shadow map, no multisampling, fewer facets, a brighter
    headlight, the light above the camera's target, fainter fences."""
    import mujoco

    q = m.vis.quality
    q.shadowsize, q.offsamples, q.numslices, q.numstacks = SHADOW_SIZE, MULTISAMPLES, SLICES, STACKS
    m.vis.headlight.ambient[:] = 0.35
    m.vis.headlight.diffuse[:] = 0.5
    if m.nlight:
        m.light_pos[0] = [*job["camera"]["lookat"][:2], 1.2]
    for g in range(m.ngeom):
        if (mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or "").startswith("fence_"):
            m.geom_rgba[g, 3] = min(m.geom_rgba[g, 3], 0.2)


def _encode(m, renderer, job: dict, a: dict) -> None:
    import av
    import mujoco

    d = mujoco.MjData(m)
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    c = job["camera"]
    cam.lookat[:], cam.distance, cam.azimuth, cam.elevation = c["lookat"], c["distance"], c["azimuth"], c["elevation"]
    draw = _Overlay(job)
    w, h = job["width"], job["height"]
    frames, n_f = a["frames"], a["frames"].shape[1]
    with av.open(job["path"], "w") as out:
        stream = out.add_stream(_codec(), rate=_fraction(job["fps"]))
        stream.width, stream.height, stream.pix_fmt = 2 * w, h, "yuv420p"
        if stream.codec_context.name == "libx264":
            stream.options = {"crf": "23", "preset": "veryfast"}
        img = None
        for f in range(n_f):
            views = []
            for v in range(frames.shape[0]):
                mujoco.mj_setState(m, d, frames[v, f], mujoco.mjtState.mjSTATE_FULLPHYSICS)
                mujoco.mj_forward(m, d)
                renderer.update_scene(d, camera=cam)
                _add_markers(renderer.scene, job["markers"])
                views.append(renderer.render())
            img = draw(np.concatenate(views, axis=1), f, a)
            for packet in stream.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                out.mux(packet)
        for _ in range(job["hold_frames"]):
            for packet in stream.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                out.mux(packet)
        for packet in stream.encode():
            out.mux(packet)


def _codec() -> str:
    import av

    for name in ("libx264", "libopenh264", "mpeg4"):
        try:
            av.codec.Codec(name, "w")
            return name
        except Exception:  # not built into this PyAV
            continue
    raise RuntimeError("PyAV has no H.264 or MPEG-4 encoder")


def _fraction(fps: float):
    from fractions import Fraction

    return Fraction(fps).limit_denominator(1000)


def _add_markers(scene, markers: list[dict]) -> None:
    import mujoco

    for mk in markers:
        if scene.ngeom >= scene.maxgeom:
            return
        mujoco.mjv_initGeom(scene.geoms[scene.ngeom], mujoco.mjtGeom.mjGEOM_CYLINDER, np.asarray(mk["size"], float),
                            np.asarray(mk["pos"], float), np.eye(3).ravel(), np.asarray(mk["rgba"], np.float32))
        scene.ngeom += 1


class _Overlay:
    """Writes the labels, time, x2 velocity and box travel onto a frame (h, 2 w, 3) with Pillow."""

    def __init__(self, job: dict):
        from PIL import ImageFont

        self.job = job
        h = job["height"]
        self.big = self._font(max(10, round(h * 0.055)), ImageFont)
        self.small = self._font(max(9, round(h * 0.042)), ImageFont)
        self.pad = max(2, round(h * 0.012))

    @staticmethod
    def _font(size: int, image_font):
        try:
            from matplotlib import font_manager

            return image_font.truetype(font_manager.findfont("DejaVu Sans"), size)
        except Exception:  # no matplotlib font: Pillow's own
            return image_font.load_default(size)

    def __call__(self, img: np.ndarray, f: int, a: dict) -> np.ndarray:
        from PIL import Image, ImageDraw

        w, h, p = self.job["width"], self.job["height"], self.pad
        texts = []  # (x, y, text, font, colour): x, y the top-left of the text's box
        line = lambda font: font.getbbox("Hg")[3] + 2 * p  # noqa: E731 (px, one line's box)
        for v, label in enumerate(self.job["labels"]):
            x = v * w + 2 * p
            texts.append((x, 2 * p, label, self.big, (255, 255, 255)))
            target = a["target"][v, f]
            speed = f"x2 velocity {round(float(a['v2'][v, f]), 3) + 0.0:+.3f} m/s"  # + 0.0: no -0.000
            speed += f" (target {target:.2f})" if np.isfinite(target) else " (no target)"
            moved = f"box moved {round(100 * float(a['travel'][v, f]), 1) + 0.0:+.1f} cm in x2"
            texts.append((x, h - 2 * p - 2 * line(self.small) - p, speed, self.small, (255, 255, 255)))
            texts.append((x, h - 2 * p - line(self.small), moved, self.small, (255, 255, 255)))
        t = f"t = {a['t'][f]:5.2f} s"
        texts.append((2 * w - 2 * p - self._width(t, self.big), 2 * p, t, self.big, (255, 230, 120)))
        if self.job["header"]:
            hd = self.job["header"]
            texts.append((2 * w - 2 * p - self._width(hd, self.small), h - 2 * p - line(self.small), hd, self.small,
                          (210, 210, 210)))
        boxes = [(x - p, y, x + self._width(text, font) + p, y + line(font)) for x, y, text, font, _ in texts]
        legend = self._legend(w - 2 * p, h - 2 * p - line(self.small), 2 * p + self._width(texts[2][2], self.small))
        if legend:
            texts += legend
            boxes.append((legend[-1][0] - p, legend[-1][1], w - p, legend[-1][1] + line(self.small)))
        img = np.array(img)
        for x0, y0, x1, y1 in boxes:  # darkened boxes behind the text
            sub = img[max(0, y0):y1, max(0, x0):x1]
            sub[:] = sub // 3
        img[:, w - 1:w + 1] = 255  # the line between the two views
        pic = Image.fromarray(img)
        draw = ImageDraw.Draw(pic)
        for x, y, text, font, colour in texts:
            draw.text((x, y + p), text, font=font, fill=colour)
        return np.asarray(pic)

    def _legend(self, right: int, y: int, left: int) -> list:
        """The markers' legend ending at x = right (px), as texts, the leftmost last; none where it would
        reach x = left."""
        out, x = [], right
        for name, rgb in reversed([mk["legend"] for mk in self.job["markers"]]):
            for text, colour in ((f" {name}", (255, 255, 255)), ("\u25cf", tuple(rgb))):
                x -= self._width(text, self.small)
                out.append((x, y, text, self.small, colour))
            x -= self._width("  ", self.small)
        return out if out[-1][0] > left + 3 * self.pad else []

    @staticmethod
    def _width(text: str, font) -> int:
        return int(font.getlength(text)) + 1


def render_push(cfg, out: str, theta_init, theta_learned, per_seed: bool = False, rollouts=None,
                log=None, **kw) -> list[dict]:
    """The videos of a push run in `out`: push.mp4 (first seed), with `per_seed` also push_seed<N>.mp4.

    theta_init, theta_learned: batched `CDMPParams` with the learner axis first, the
    configured seeds first in `cfg.seeds` order (e.g. `push.build`'s theta0 and the final
    learner states' theta). rollouts: (S,) rollouts each learner learned from, for the labels.
    Where no video can be made, prints one line to `log` (default stderr) and returns what was made.
    `kw` goes to `render_rollouts`. Returns its results, one per file.
    """
    import shutil

    done = []
    for i, seed in enumerate(cfg.seeds if per_seed else cfg.seeds[:1]):
        path = os.path.join(out, video_name(None if i == 0 else seed))
        try:
            r = render_rollouts(cfg, _one(theta_init, i), _one(theta_learned, i), path, seed=seed,
                                rollouts=None if rollouts is None else int(np.asarray(rollouts)[i]), **kw)
        except RenderUnavailable as e:
            print(f"push: {e}; the results are unaffected", file=log or sys.stderr)
            return done
        done.append(r)
        if i == 0 and per_seed:  # the first seed's per-seed video is push.mp4
            shutil.copyfile(path, os.path.join(out, video_name(seed)))
            done.append({**r, "path": os.path.join(out, video_name(seed))})
    return done


def learned_params(results_dir: str, seed: int | None = None):
    """(cfg, seed, learner index, theta_init, theta_learned, rollouts) of a push run's folder.

    cfg: the `PushConfig` echoed in metrics.json; theta_learned: that seed's learner in
    checkpoint.npz; theta_init: rebuilt from the seed's demonstration (`push.build`).
    """
    from experiments import inputs, pushing_task as push
    from saphari_jax.cdmp import CDMPParams
    from saphari_jax.config import InputError
    from saphari_jax.engine import checkpoint

    ckpt, metrics_path = os.path.join(results_dir, inputs.CKPT), os.path.join(results_dir, "metrics.json")
    for p in (ckpt, metrics_path):
        if not os.path.isfile(p):
            raise InputError(f"{results_dir!r} is not a finished push run's folder: no {os.path.basename(p)}")
    with open(metrics_path) as f:
        try:
            metrics = json.load(f)
        except json.JSONDecodeError as e:
            raise InputError(f"{metrics_path} is not valid JSON ({e})") from None
    if not isinstance(metrics, dict) or not isinstance(metrics.get("config"), dict):
        raise InputError(f"{metrics_path} holds no run config (its \"config\" object)")
    cfg = push.PushConfig.from_dict(metrics["config"]).validate()
    seeds = list(cfg.seeds)
    seed = seeds[0] if seed is None else seed
    if seed not in seeds:
        raise InputError(f"--seed {seed} is not a seed of this run; allowed: one of {seeds}")
    i = seeds.index(seed)
    arrays, meta = checkpoint.read(ckpt)  # its digest checked
    inputs.check_record(results_dir, "metrics.json", metrics, meta)
    try:
        inputs.check_learned(arrays, n_learners=len(cfg.learner_labels()), n_basis=cfg.n_basis)
    except ValueError as e:
        raise InputError(f"{ckpt} is not this run's checkpoint: {e}") from None
    tx, tp, kv = (arrays[f".theta.{k}"] for k in ("theta_x", "theta_p", "kappa_v"))
    learned = CDMPParams(tx[i], tp[i], kv[i])
    rollouts = int(arrays[".n_rollouts"][i]) if ".n_rollouts" in arrays else None
    theta0 = push.build(dataclasses.replace(cfg, seeds=(seed,)))[5]  # also sets the run's precision
    return cfg, seed, i, _one(theta0, 0), learned, rollouts


def render_from_results(results_dir: str, seed: int | None = None, out: str | None = None,
                        overwrite: bool = True, **kw) -> dict:
    """Renders a finished push run's seed (default its first) without learning again.

    Writes `out` (default: results_dir/push.mp4 for the first seed, push_seed<N>.mp4 for
    another), an .mp4 in a writable folder; an existing file only with `overwrite`. `kw` goes
    to `render_rollouts`. Returns its result.
    """
    from experiments import inputs

    cfg, seed, i, theta0, learned, rollouts = learned_params(results_dir, seed)
    if out is None:
        out = os.path.join(results_dir, video_name(None if i == 0 else seed))
    real = os.path.realpath(out)
    folder = os.path.dirname(real) or "."
    if os.path.isdir(out):
        raise inputs.InputError(f"--out = {out!r} is a folder; allowed: a video file name ending in .mp4 (e.g. "
                                f"{os.path.join(out, 'push.mp4')!r})", field="--out")
    if not out.endswith(".mp4"):
        raise inputs.InputError(f"--out = {out!r} is out of range; allowed: a file name ending in .mp4", field="--out")
    if any(real == r or real.startswith(r + os.sep) for r in ("/proc", "/sys", "/dev")):
        raise inputs.InputError(f"--out = {out!r} lies under /proc, /sys or /dev; choose a file in a folder of yours",
                                field="--out")
    if not (os.path.isdir(folder) and os.access(folder, os.W_OK)):
        raise inputs.InputError(f"--out = {out!r}: its folder {folder!r} is not a writable folder", field="--out")
    if os.path.lexists(out) and not overwrite:
        raise inputs.InputError(f"--out = {out!r} exists; pass --overwrite to replace it, or choose another --out",
                                field="--out")
    return render_rollouts(cfg, theta0, learned, out, seed=seed, rollouts=rollouts, **kw)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("results", metavar="RESULTS_DIR",
                   help="folder of a finished push run (its checkpoint.npz and metrics.json)")
    p.add_argument("--seed", type=int, help="the random seed to show (default: the run's first)")
    p.add_argument("--out", help="video file, a path as any other (a bare name is written in the current "
                                 "folder, not in RESULTS_DIR; default: RESULTS_DIR/push.mp4, or push_seed<N>.mp4 "
                                 "for --seed N other than the first)")
    p.add_argument("--fps", type=float, default=FPS, help="video frames per second (default: %(default)s)")
    p.add_argument("--width", type=int, default=WIDTH,
                   help="width in pixels of each of the two side-by-side views (default: %(default)s)")
    p.add_argument("--height", type=int, default=HEIGHT, help="height in pixels (default: %(default)s)")
    p.add_argument("--overwrite", action="store_true", help="replace the video file if it exists")
    p.epilog = ("examples:\n  saphari-jax render results/push --overwrite\n      push.mp4 again (a push run "
                "renders it already; --no-video leaves it out)\n  saphari-jax render results/push --seed 3\n      "
                "another random seed's video: results/push/push_seed3.mp4")
    p.formatter_class = argparse.RawDescriptionHelpFormatter


def main(args: argparse.Namespace) -> int:
    from experiments import inputs

    @inputs.one_line_errors("render")
    def run(args) -> int:
        for name, lo, hi in (("fps", 1, 100), ("width", 16, 1920), ("height", 16, 1080)):
            v = getattr(args, name)
            if not (lo <= v <= hi):
                raise inputs.InputError(f"--{name} = {v} is out of range; allowed: a number in [{lo}, {hi}]")
        try:
            r = render_from_results(args.results, args.seed, args.out, overwrite=args.overwrite, fps=args.fps,
                                    width=args.width, height=args.height)
        except RenderUnavailable as e:
            print(f"saphari-jax render: {e}", file=sys.stderr)
            return 1
        print(f"Wrote {r['path']} ({r['frames']} frames, {r['video_s']:.1f} s of video, rendered in "
              f"{r['simulate_s'] + r['render_s']:.1f} s)")
        return 0

    return run(args)


if __name__ == "__main__":
    if sys.argv[1:2] == ["--worker"]:  # the render process (`_run_worker`)
        sys.exit(_worker(sys.argv[2]))
    parser = argparse.ArgumentParser(prog="python -m experiments.render", description=__doc__.splitlines()[0])
    add_arguments(parser)
    sys.exit(main(parser.parse_args()))
