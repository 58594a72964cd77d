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


class _Trace(NamedTuple):
    obs: Any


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
    return _Res(_Trace(obs), met, np.zeros(s, bool))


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


def _summary(err, peak, f, box, k, across=(0.0, 0.0)):
    """box: m along x2 past the demonstration's box (negative: short of it); across: m along x1."""
    final_box = [[-0.5 + a, 0.54 + b, 0.1] for a, b in zip(across, box)]
    return {"window_speed_err": err, "peak_v2": peak, "whole_f_ext_mean": f, "final_box": final_box,
            "window_k_eig_max_mean": k}


@pytest.mark.parametrize("final, costs, expect", [
    (_summary([0.03, 0.03], [0.15, 0.15], [1.0, 1.0], [0.0, 0.01], [450, 450]), [2.0, 2.0], [1, 1, 1, 1, 1]),
    (_summary([0.034, 0.034], [0.15, 0.15], [1.0, 1.0], [0.0, 0.01], [450, 450]), [2.0, 2.0], [0, 1, 1, 1, 1]),
    (_summary([0.03, 0.03], [0.25, 0.15], [1.0, 1.0], [0.0, -0.03], [450, 450]), [2.0, 3.5], [1, 0, 0, 0, 1]),
    (_summary([0.03, 0.03], [0.15, 0.15], [1.0, 1.0], [0.0, 0.05], [450, 450]), [2.0, 2.0], [1, 1, 1, 1, 1]),
    (_summary([0.03, 0.03], [0.15, 0.15], [1.0, 1.0], [0.0, 0.0], [450, 450], [0.0, -0.03]), [2.0, 2.0],
     [1, 1, 0, 1, 1]),
    (_summary([0.03, 0.03], [0.15, 0.15], [2.5, 1.0], [0.0, 0.0], [400, 400]), [2.0, 2.0], [1, 1, 0, 1, 0]),
])
def test_claims_pass_and_fail(final, costs, expect):
    """Initial: error 0.056, peak 0.24 m/s, 1.5 N, cost 3; a claim passes only on its own numbers (the
    box: refused short of the demonstration's or off it across, not past it along the edge)."""
    init = _summary([0.056, 0.056], [0.24, 0.24], [1.5, 1.5], [0.0, 0.0], [400, 400])
    rows = report.claims(init, final, [3.0, 3.0], costs)
    assert [int(r["pass"]) for r in rows] == expect
    md = report.claims_markdown(rows)
    assert md.count("\n") == len(rows) + 2


def test_ci95_student_t():
    x = np.array([1.0, 2.0, 4.0])
    assert report.ci95(x) == pytest.approx(4.303 * np.std(x, ddof=1) / np.sqrt(3))
    assert np.isnan(report.ci95(np.array([1.0])))
