"""experiments/report.py: phase metrics against NumPy by hand, the claims' pass/fail logic, CIs."""

from typing import Any, NamedTuple

import numpy as np
import pytest

from experiments import report


class _Obs(NamedTuple):
    x: Any
    xd: Any
    f_ext: Any
    t: Any
    x_obj: Any


class _Action(NamedTuple):
    k: Any


class _Trace(NamedTuple):
    obs: Any
    action: Any


class _Res(NamedTuple):
    trace: Any
    metrics: dict
    diverged: Any


def _fake(s=2, n=100, seed=0):
    rng = np.random.default_rng(seed)
    t = np.tile(np.arange(1, n + 1) * 0.1, (s, 1))
    xd = rng.normal(size=(s, n, 3))
    obs = _Obs(x=rng.normal(size=(s, n, 3)), xd=xd, f_ext=rng.normal(size=(s, n, 3)), t=t,
               x_obj=rng.normal(size=(s, n, 3)))
    met = {"k_eig": np.sort(rng.uniform(300, 500, size=(s, n, 3)), -1), "vel_err": rng.uniform(size=(s, n))}
    a = rng.normal(size=(s, n, 3, 3))
    k = 400.0 * np.eye(3) + 10.0 * (a + np.swapaxes(a, -1, -2))  # (S, N, 3, 3) N/m, symmetric
    return _Res(_Trace(obs, _Action(k)), met, np.zeros(s, bool))


def test_phase_metrics_by_hand():
    res, window = _fake(), (2.0, 6.0)
    out = report.rollout_summary(res, window, 0.1)
    t = res.trace.obs.t[0]
    win, after = (t >= 2.0) & (t <= 6.0), t > 6.0
    v2, f = res.trace.obs.xd[..., 1], np.linalg.norm(res.trace.obs.f_ext, axis=-1)
    np.testing.assert_allclose(out["window_speed_err"], np.abs(v2[:, win] - 0.1).mean(1), rtol=1e-12)
    np.testing.assert_allclose(out["after_speed_err"], np.abs(v2[:, after]).mean(1), rtol=1e-12)
    np.testing.assert_allclose(out["after_f_ext_mean"], f[:, after].mean(1), rtol=1e-12)
    np.testing.assert_allclose(out["whole_f_ext_mean"], f.mean(1), rtol=1e-12)
    np.testing.assert_allclose(out["peak_v2"], v2.max(1), rtol=1e-12)
    np.testing.assert_allclose(out["window_k_eig_max_mean"], res.metrics["k_eig"][:, win, -1].mean(1), rtol=1e-12)
    k = res.trace.action.k
    np.testing.assert_allclose(out["window_k_along_mean"], k[:, win, 1, 1].mean(1), rtol=1e-12)  # push along x2
    np.testing.assert_allclose(out["after_k_across_mean"], k[:, after, 0, 0].mean(1), rtol=1e-12)
    u = np.array([0.6, 0.8, 0.0])  # another push direction: u^T K u by hand
    tilted = report.rollout_summary(res, window, 0.1, push_dir=u)
    np.testing.assert_allclose(tilted["window_k_along_mean"],
                               np.einsum("i,snij,j->sn", u, k, u)[:, win].mean(1), rtol=1e-12)


def _summary(err, peak, f, box, k, across=(0.0, 0.0), k_after=None):
    """box: m along x2 past the demonstration's box (negative: short of it); across: m along x1;
    k, k_after: N/m, largest stiffness eigenvalue in and after the window (k_after defaults to 400)."""
    final_box = [[-0.5 + a, 0.54 + b, 0.1] for a, b in zip(across, box)]
    k_after = [400.0] * len(k) if k_after is None else k_after
    return {"window_speed_err": err, "peak_v2": peak, "whole_f_ext_mean": f, "final_box": final_box,
            "window_k_eig_max_mean": k, "after_k_eig_max_mean": k_after,
            "window_k_along_mean": k, "window_k_across_mean": [400.0] * len(k)}


# the attractor-only learners' final: cost 2.2 (C-PI2's 2.0 is 0.909x) and window error 0.031 m/s
_ABL = {"cost": [2.2, 2.2], "window_speed_err": [0.031, 0.031]}


@pytest.mark.parametrize("final, costs, ablation, expect", [
    (_summary([0.03, 0.03], [0.15, 0.15], [1.0, 1.0], [0.0, 0.01], [450, 450]), [2.0, 2.0], _ABL,
     [1, 1, 1, 1, 1, 1]),
    (_summary([0.034, 0.034], [0.15, 0.15], [1.0, 1.0], [0.0, 0.01], [450, 450]), [2.0, 2.0], _ABL,
     [0, 1, 1, 1, 0, 1]),  # the window error is worse than the attractor-only learners' 0.031
    (_summary([0.03, 0.03], [0.25, 0.15], [1.0, 1.0], [0.0, -0.03], [450, 450]), [2.0, 3.5], _ABL,
     [1, 0, 0, 0, 0, 1]),
    (_summary([0.03, 0.03], [0.15, 0.15], [1.0, 1.0], [0.0, 0.05], [450, 450]), [2.0, 2.0], _ABL,
     [1, 1, 1, 1, 1, 1]),
    (_summary([0.03, 0.03], [0.15, 0.15], [1.0, 1.0], [0.0, 0.0], [450, 450], [0.0, -0.03]), [2.0, 2.0], _ABL,
     [1, 1, 0, 1, 1, 1]),
    (_summary([0.03, 0.03], [0.15, 0.15], [2.5, 1.0], [0.0, 0.0], [400, 400]), [2.0, 2.0], _ABL,
     [1, 1, 0, 1, 1, 0]),
    # cost 2.0 against 2.05 is 0.976x: not the 0.95x the ablation claim asks
    (_summary([0.03, 0.03], [0.15, 0.15], [1.0, 1.0], [0.0, 0.0], [450, 450]), [2.0, 2.0],
     {"cost": [2.05, 2.05], "window_speed_err": [0.031, 0.031]}, [1, 1, 1, 1, 0, 1]),
    (_summary([0.03, 0.03], [0.15, 0.15], [1.0, 1.0], [0.0, 0.0], [450, 450]), [2.0, 2.0], None,
     [1, 1, 1, 1, 0, 1]),  # no ablation run: the claim cannot pass
    # the stiffness rises 50 N/m in the window but 30 after it (more than half): fails
    (_summary([0.03, 0.03], [0.15, 0.15], [1.0, 1.0], [0.0, 0.0], [450, 450], k_after=[430, 430]), [2.0, 2.0],
     _ABL, [1, 1, 1, 1, 1, 0]),
    # ... 25 after it: passes; a rise of 39 N/m in the window is too small
    (_summary([0.03, 0.03], [0.15, 0.15], [1.0, 1.0], [0.0, 0.0], [450, 450], k_after=[425, 425]), [2.0, 2.0],
     _ABL, [1, 1, 1, 1, 1, 1]),
    (_summary([0.03, 0.03], [0.15, 0.15], [1.0, 1.0], [0.0, 0.0], [439, 439], k_after=[390, 390]), [2.0, 2.0],
     _ABL, [1, 1, 1, 1, 1, 0]),
])
def test_claims_pass_and_fail(final, costs, ablation, expect):
    """Initial: error 0.056, peak 0.24 m/s, 1.5 N, cost 3, stiffness 400 N/m; a claim passes only on its own
    numbers (the box: refused short of the demonstration's or off it across, not past it along the edge)."""
    init = _summary([0.056, 0.056], [0.24, 0.24], [1.5, 1.5], [0.0, 0.0], [400, 400])
    rows = report.claims(init, final, [3.0, 3.0], costs, ablation)
    assert [int(r["pass"]) for r in rows] == expect
    md = report.claims_markdown(rows)
    assert md.count("\n") == len(rows) + 2


def test_ci95_student_t():
    x = np.array([1.0, 2.0, 4.0])
    assert report.ci95(x) == pytest.approx(4.303 * np.std(x, ddof=1) / np.sqrt(3))
    assert np.isnan(report.ci95(np.array([1.0])))


def _metrics_of(res, window, v_target=0.1):
    """A push run's metrics as write_push builds them (one learner per random seed, no ablation)."""
    init = report.rollout_summary(res, window, v_target)
    final = report.rollout_summary(res, window, v_target, x_obj_ref=init["final_box"])
    s = len(init["peak_v2"])
    init["cost"], final["cost"] = [3.0] * s, [2.0] * s
    t = np.asarray(res.trace.obs.t[0])
    return report.strict_json({
        "config": {"v_target": v_target, "seeds": list(range(s))},
        "target_window_s": list(window), "rollout_s": [float(t[0]), float(t[-1])],
        "phases_without_samples": [p for p, m in report.phase_masks(t, window).items() if not m.any()],
        "initial": init, "final": final, "cost_ratio_initial_over_final": [1.5] * s,
        "random_seeds_no_longer_pushing_the_box": [],
        "claims": [{**c, "measured": report._na(c["measured"])} for c in report.claims(init, final, [3.0] * s,
                                                                                        [2.0] * s)],
        "timing_s": {"total_s": 1.0, "first_call_s": 0.5}})


@pytest.mark.parametrize("window, empty", [((2.0, 12.0), ["after"]), ((11.0, 12.0), ["window", "after"])])
def test_a_phase_without_samples_is_null_and_noted(window, empty, capsys):
    """The rollout (0.1-10 s) ends inside or before eq. (24)'s window: no NumPy warning, null in strict
    JSON, "n/a" and one note line in the summary, never "nan"."""
    import json
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        metrics = _metrics_of(_fake(), window)
        report.print_push(metrics, "OUT")
    assert metrics["phases_without_samples"] == empty
    text = json.dumps(metrics, allow_nan=False)
    assert metrics["final"]["after_f_ext_mean"] == [None, None] and "NaN" not in text
    out = capsys.readouterr().out
    assert "nan" not in out.lower() and "n/a (no samples in the phase)" in out and out.rstrip().endswith(
        "null in metrics.json"), out
    assert sum("note:" in line for line in out.splitlines()) == 1 and "Wrote OUT" in out
    report.print_push(metrics, "OUT", wrote=False)
    assert "Results in OUT" in capsys.readouterr().out


def test_help_ends_with_examples_and_shows_plain_choices(capsys):
    from saphari_jax import cli

    for cmd in [[]] + [[name] for name in cli.COMMANDS]:
        with pytest.raises(SystemExit):
            cli.main(cmd + ["--help"])
        out = capsys.readouterr().out
        assert "\nexamples:\n" in out and out.rstrip().splitlines()[-1].strip(), cmd
        assert "['" not in out and "K + k" not in out and "caller must" not in out and "mj_model" not in out, cmd


def test_progress_bar_figures_are_named():
    from saphari_jax.engine import parallel

    assert parallel.cost_text([3.0, 1.0], 2) == ("noise-free cost: mean 2, best 1 (all 2 learners, any "
                                                 "attractor-only twins included)")
    assert "none finite" in parallel.cost_text([], 4)


def test_a_finished_run_missing_a_file_is_not_finished(tmp_path):
    """A run stopped while writing its figures: `finished_push` says so, and `--resume` writes them again."""
    from experiments import inputs
    from saphari_jax.engine import checkpoint

    cfg = {"robot": "pusher", "seeds": [0]}
    checkpoint.save(str(tmp_path / inputs.CKPT), {"a": np.zeros(2)}, meta=inputs.run_meta(cfg, 1))
    report.write_json(str(tmp_path / "metrics.json"), {"config": cfg,
                                                       "checkpoint": inputs.checkpoint_record(str(tmp_path))})
    assert report.finished_push(str(tmp_path), cfg) is None  # only metrics.json
    for name in report.PUSH_FILES[1:]:
        (tmp_path / name).write_text("x")
    assert report.finished_push(str(tmp_path), cfg)["config"] == cfg
    assert report.finished_push(str(tmp_path), dict(cfg, robot="arm")) is None  # ext_torque.png missing
    (tmp_path / "velocity.png").unlink()
    assert report.finished_push(str(tmp_path), cfg) is None


def test_a_finished_run_whose_checkpoint_is_another_runs_is_refused(tmp_path):
    """metrics.json records the checkpoint it came from: a checkpoint of another config, or another
    checkpoint of the same config, is refused naming what differs."""
    from experiments import inputs
    from saphari_jax.engine import checkpoint

    cfg = {"robot": "pusher", "seeds": [0]}
    ckpt = str(tmp_path / inputs.CKPT)
    checkpoint.save(ckpt, {"a": np.zeros(2)}, meta=inputs.run_meta(cfg, 1))
    report.write_json(str(tmp_path / "metrics.json"), {"config": cfg,
                                                       "checkpoint": inputs.checkpoint_record(str(tmp_path))})
    for name in report.PUSH_FILES[1:]:
        (tmp_path / name).write_text("x")
    assert report.finished_push(str(tmp_path), cfg)["config"] == cfg
    checkpoint.save(ckpt, {"a": np.ones(2)}, meta=inputs.run_meta(cfg, 1))  # same config, other arrays
    with pytest.raises(inputs.InputError, match=r"checkpoint.npz does not belong to the run metrics.json records: "
                       r"metrics.json records checkpoint digest [0-9a-f]{12}\.\.\., the checkpoint has"):
        report.finished_push(str(tmp_path), cfg)
    checkpoint.save(ckpt, {"a": np.zeros(2)}, meta=inputs.run_meta(dict(cfg, seeds=[1]), 1))
    with pytest.raises(inputs.InputError, match=r"metrics.json has seeds=\[0\], the checkpoint seeds=\[1\]"):
        report.finished_push(str(tmp_path), cfg)
    report.write_json(str(tmp_path / "metrics.json"), {"config": dict(cfg, seeds=[1])})  # an older metrics.json
    with pytest.raises(inputs.InputError, match=r"records no checkpoint digest"):
        report.finished_push(str(tmp_path), cfg)
