"""Videos of the push: a short clip rendered offscreen (EGL), read back, and checked frame by frame."""

import argparse
import dataclasses
import json
import os

import numpy as np
import pytest

from experiments import push, render
from saphari_jax.engine import checkpoint

av = pytest.importorskip("av", reason="PyAV (the video encoder) is not installed")

# 2 s of pushing: the demonstration starts at 0.5 s and reaches the goal in 1.5 s, so the box moves
TINY = {"seeds": [3, 4], "total_rollouts": 10, "physics": {"duration": 2.0}, "demo_t_move": 1.5}
W, H = 320, 180  # px, one view


@pytest.fixture(scope="module")
def tiny():
    """cfg, theta0 (both seeds' initial CDMPs), learned (a stand-in: attractors 3 cm further in x2),
    and `push.build`'s states, basis, cost and cost weights w."""
    cfg = push.PushConfig.from_dict(TINY).resolved().validate()
    _, basis, cost, _, states, theta0, w = push.build(cfg)
    shift = np.zeros(3)
    shift[1] = 0.03
    learned = theta0._replace(theta_x=np.asarray(theta0.theta_x) + shift)
    return argparse.Namespace(cfg=cfg, theta0=theta0, learned=learned, states=states, basis=basis, cost=cost, w=w)


def read_frames(path):
    with av.open(path) as c:
        stream = c.streams.video[0]
        codec, rate = stream.codec_context.name, float(stream.average_rate)
        frames = np.stack([f.to_ndarray(format="rgb24") for f in c.decode(video=0)])
    return codec, rate, frames


def blue_centroid(view):
    """Column (px) of the box's pixels (saturated blue), or NaN where none."""
    v = view.astype(int)
    mask = (v[..., 2] > 110) & (v[..., 2] > v[..., 0] + 60) & (v[..., 2] > v[..., 1] + 25)
    cols = np.nonzero(mask)[1]
    return cols.mean() if cols.size > 50 else np.nan


def render_or_skip(*args, **kw):
    try:
        return render.render_rollouts(*args, **kw)
    except render.RenderUnavailable as e:
        pytest.skip(str(e))


@pytest.mark.slow
def test_clip_shows_the_push(tiny, tmp_path):
    cfg, theta0, learned = tiny.cfg, tiny.theta0, tiny.learned
    path = str(tmp_path / "push.mp4")
    r = render_or_skip(cfg, render._one(theta0, 0), render._one(learned, 0), path, seed=3, rollouts=10,
                       width=W, height=H)
    with open(path, "rb") as f:
        head = f.read(12)
    assert head[4:8] == b"ftyp"  # an MP4 (ISO base media) file
    codec, rate, frames = read_frames(path)
    assert codec in ("h264", "mpeg4")
    assert rate == pytest.approx(25.0) == pytest.approx(r["fps"])
    n_shown = int(round(2.0 * 25)) + 1  # 0, 0.04, ..., 2.0 s
    assert frames.shape == (r["frames"], H, 2 * W, 3) and r["frames"] > n_shown  # the end is held
    assert r["size"] == [2 * W, H]
    # frames change over time while the pusher moves, and stand still in the held end
    diffs = np.abs(np.diff(frames[:n_shown].astype(int), axis=0)).mean(axis=(1, 2, 3))
    assert np.count_nonzero(diffs > 0.05) > n_shown // 3
    assert np.abs(frames[-1].astype(int) - frames[n_shown - 1].astype(int)).mean() < 2.0
    # the box moves in the simulation and on the screen: left to right in both views
    assert min(r["box_travel_m"]) > 0.05
    for v in range(2):
        view = lambda f: frames[f][:, v * W:(v + 1) * W]  # noqa: E731
        x0, x1 = blue_centroid(view(0)), blue_centroid(view(n_shown - 1))
        assert np.isfinite(x0) and np.isfinite(x1)
        assert x1 - x0 > 0.1 * W, (v, x0, x1)
    # the two views differ once the policies do
    assert np.abs(frames[n_shown - 1, :, :W].astype(int) - frames[n_shown - 1, :, W:].astype(int)).mean() > 0.5
    assert r["render_s"] > 0 and r["backend"] in render.BACKENDS


def test_no_opengl_is_one_line(tiny, tmp_path, monkeypatch, capsys):
    cfg, theta0, learned = tiny.cfg, tiny.theta0, tiny.learned
    monkeypatch.setenv("MUJOCO_GL", "disable")  # MuJoCo makes no context
    path = str(tmp_path / "push.mp4")
    with pytest.raises(render.RenderUnavailable) as e:
        render.render_rollouts(cfg, render._one(theta0, 0), render._one(learned, 0), path, width=W, height=H)
    msg = str(e.value)
    assert "\n" not in msg and "OpenGL" in msg and "MUJOCO_GL=disable" in msg
    assert render.render_push(cfg, str(tmp_path), theta0, learned) == []
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no OpenGL context" in err[0] and "results are unaffected" in err[0]
    assert not os.path.exists(path)


def fake_results(folder, cfg, states, learned):
    """A push run's folder as `push.run` leaves it, without learning: metrics.json and checkpoint.npz."""
    import jax

    from experiments import inputs

    states = jax.device_get(states)._replace(theta=learned)
    if cfg.runs_ablation:  # the attractor-only twins after the configured learners
        states = jax.tree.map(lambda a: np.concatenate([a, a]), states)
    os.makedirs(folder, exist_ok=True)
    checkpoint.save(os.path.join(folder, "checkpoint.npz"), states,
                    meta={**inputs.run_meta(cfg.to_dict(), cfg.n_tells), "n_done": 1, "rows": []})
    with open(os.path.join(folder, "metrics.json"), "w") as f:
        json.dump({"config": cfg.to_dict(), "checkpoint": inputs.checkpoint_record(folder)}, f)


@pytest.mark.slow
def test_render_from_results(tiny, tmp_path, capsys):
    cfg, theta0, learned, states = tiny.cfg, tiny.theta0, tiny.learned, tiny.states
    folder = str(tmp_path / "run")
    fake_results(folder, cfg, states, learned)
    p = argparse.ArgumentParser()
    render.add_arguments(p)
    assert render.main(p.parse_args([folder, "--seed", "5"])) == 2  # not a seed of the run
    assert "--seed 5" in capsys.readouterr().err
    assert render.main(p.parse_args([str(tmp_path / "none")])) == 2
    assert "not a finished push run's folder" in capsys.readouterr().err
    rc = render.main(p.parse_args([folder, "--seed", "4", "--width", str(W), "--height", str(H), "--fps", "10"]))
    out = capsys.readouterr()
    if rc == 1 and "no OpenGL context" in out.err:
        pytest.skip(out.err.strip())
    assert rc == 0, out.err
    path = os.path.join(folder, render.video_name(4))
    assert f"Wrote {path}" in out.out
    _, rate, frames = read_frames(path)
    assert rate == pytest.approx(10.0) and frames.shape[1:] == (H, 2 * W, 3)
    # the video shows that seed's policies: the learned one from the checkpoint, the initial one rebuilt
    cfg_r, seed, i, th0, th1, _ = render.learned_params(folder, 4)
    assert (seed, i) == (4, 1) and dataclasses.asdict(cfg_r) == dataclasses.asdict(cfg)
    np.testing.assert_allclose(th0.theta_x, np.asarray(theta0.theta_x)[1])
    np.testing.assert_allclose(th1.theta_x, np.asarray(learned.theta_x)[1])


@pytest.mark.slow
def test_render_push_per_seed(tiny, tmp_path):
    cfg, theta0, learned = tiny.cfg, tiny.theta0, tiny.learned
    out = str(tmp_path)
    done = render.render_push(cfg, out, theta0, learned, per_seed=True, rollouts=[10, 10], width=W, height=H,
                              fps=10)
    if not done:
        pytest.skip("no OpenGL context")
    names = sorted(os.path.basename(r["path"]) for r in done)
    assert names == ["push.mp4", "push_seed3.mp4", "push_seed4.mp4"]
    with open(os.path.join(out, "push.mp4"), "rb") as a, open(os.path.join(out, "push_seed3.mp4"), "rb") as b:
        assert a.read() == b.read()  # the first seed's own video is push.mp4
    f3, f4 = (read_frames(os.path.join(out, f"push_seed{s}.mp4"))[2] for s in (3, 4))
    assert f3.shape == f4.shape and np.abs(f3[-1].astype(int) - f4[-1].astype(int)).mean() > 0.1  # other demos


def test_replay_is_the_runs_rollout(tiny):
    """The video's states are the native evaluation's rollouts (the run's noise-free cost): same box path."""
    import jax

    from saphari_jax.engine.native import make_native_eval

    cfg, theta0, learned = tiny.cfg, tiny.theta0, tiny.learned
    evaluate = make_native_eval(cfg.physics_config(), tiny.basis, tiny.cost)
    _, res = evaluate(jax.tree.map(np.asarray, learned), tiny.w)
    sim = render.simulate(cfg, [render._one(learned, 0), render._one(learned, 1)])
    box = render._box_centre(sim["model"], sim["states"][:, sim["n_sub"] - 1::sim["n_sub"]])  # (2, N, 3)
    np.testing.assert_allclose(box, np.asarray(res.trace.obs.x_obj), atol=1e-9)
    np.testing.assert_allclose(sim["xd"][:, 1:], np.asarray(res.trace.obs.xd), atol=1e-9)
