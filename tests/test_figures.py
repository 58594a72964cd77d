"""Figures: bands of non-negative quantities stay non-negative, every named artist is in a legend,
no legend covers a panel's data area; results are written as strict JSON."""

import json
import math
import types

import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg

from experiments import modulation, report, sweep_report
from experiments.push import SWEEPABLE


def _named(ax) -> set[str]:
    """Labels of the lines, patches and collections drawn in ax that a legend should name."""
    from matplotlib.collections import Collection
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch
    from matplotlib.spines import Spine

    return {a.get_label() for a in ax.get_children()
            if isinstance(a, (Line2D, Patch, Collection)) and not isinstance(a, Spine) and a is not ax.patch
            and isinstance(a.get_label(), str) and a.get_label() and not a.get_label().startswith("_")
            and a.get_visible()}


def check_legends(fig) -> None:
    """Every named artist is in a legend; no legend's box overlaps a visible panel."""
    renderer = FigureCanvasAgg(fig).get_renderer()
    fig.draw(renderer)
    legends = list(fig.legends) + [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None]
    assert legends, "no legend"
    texts = {t.get_text() for leg in legends for t in leg.get_texts()}
    for ax in fig.axes:
        if not ax.get_visible():
            continue
        missing = _named(ax) - texts
        assert not missing, f"{ax.get_title()!r}: not in a legend: {missing}"
        box = ax.get_window_extent(renderer)
        for leg in legends:
            lb = leg.get_window_extent(renderer)
            w = min(box.x1, lb.x1) - max(box.x0, lb.x0)
            h = min(box.y1, lb.y1) - max(box.y0, lb.y0)
            assert w <= 0 or h <= 0, f"the legend covers {ax.get_title()!r}: {lb} over {box}"


def _band_lows(ax) -> list[float]:
    """The lowest y of each filled band (fill_between) in ax."""
    from matplotlib.collections import FillBetweenPolyCollection, PolyCollection

    out = []
    for c in ax.collections:
        if isinstance(c, (FillBetweenPolyCollection, PolyCollection)) and c.get_paths():
            out.append(min(float(np.nanmin(p.vertices[:, 1])) for p in c.get_paths()))
    return out


@pytest.mark.parametrize("n", [2, 3, 5, 20])
def test_bootstrap_band_of_a_non_negative_series_stays_non_negative(n):
    rng = np.random.default_rng(n)
    y = rng.exponential(1.0, size=(n, 200)) * (rng.uniform(size=(n, 200)) < 0.3)  # mostly zeros, spiky
    lo, hi = report.bootstrap_ci(y)
    mean = y.mean(0)
    assert np.all(lo >= 0) and np.all(lo <= mean + 1e-12) and np.all(mean <= hi + 1e-12)
    assert np.any(mean - report.ci95(y) < 0)  # the Student-t band this replaces goes below zero here
    assert report.bootstrap_ci(y[:1]) is None
    np.testing.assert_array_equal(report.bootstrap_ci(y)[0], lo)  # the same band every time


def _fake_result(s=3, n=120, seed=0, tau=False):
    rng = np.random.default_rng(seed)
    t = np.tile(np.arange(1, n + 1) * 0.1, (s, 1))
    f_ext = rng.normal(size=(s, n, 3)) * (rng.uniform(size=(s, n, 1)) < 0.2) * 5.0
    obs = types.SimpleNamespace(t=t, xd=rng.normal(0.05, 0.05, size=(s, n, 3)), f_ext=f_ext)
    metrics = {"k_eig": np.sort(rng.uniform(0, 500, size=(s, n, 3)), -1)}
    if tau:
        metrics["tau_ext"] = np.abs(rng.normal(size=(s, n)))
    return types.SimpleNamespace(trace=types.SimpleNamespace(obs=obs), metrics=metrics)


@pytest.mark.parametrize("n_seeds", [1, 3])
def test_trace_figures_name_everything_and_keep_norms_non_negative(n_seeds):
    r0, r1 = _fake_result(n_seeds, tau=True), _fake_result(n_seeds, seed=1, tau=True)
    t = r0.trace.obs.t[0]
    for name, fn, ylabel, title in report.trace_series(r0):
        fig = report.trace_figure(t, fn(r0), fn(r1), ylabel, title, 20, (2.0, 6.0),
                                  0.1 if name == "velocity" else None)
        check_legends(fig)
        lows = _band_lows(fig.axes[0])
        assert len(lows) == (2 if n_seeds > 1 else 0)
        if name != "velocity":  # a norm or eigenvalues
            assert min(lows, default=0.0) >= 0, (name, lows)


def test_learning_curve_figure():
    rng = np.random.default_rng(0)
    curve = rng.uniform(1e6, 5e7, size=(4, 8))
    fig = report.learning_curve_plot(np.arange(8) * 5.0, curve, [0, 1, 2, 3])
    check_legends(fig)
    assert "each random seed" in {t.get_text() for t in fig.legends[0].get_texts()}
    assert min(_band_lows(fig.axes[0])) >= 0


def test_sweep_figures(tmp_path):
    seeds, tells = [0, 1, 2], 4
    rng = np.random.default_rng(0)
    table, rows = [], []
    base = {k: 1.0 for k in SWEEPABLE}
    for j, (xi, pf) in enumerate((xi, pf) for pf in (0.01, 0.02) for xi in (0.01, 0.02, 0.04)):
        finals = rng.uniform(1e6, 4e7, size=3)
        table.append({"setting": j, "values": {**base, "xi_x": xi, "p_factor": pf}, "final_cost": finals.tolist()})
        for s in seeds:
            rows += [{"setting": j, "seed": s, "tell": k + 1, "rollouts": 10 + 5 * k, "cost": float(c)}
                     for k, c in enumerate(rng.uniform(1e6, 4e7, size=tells))]
    cfg = types.SimpleNamespace(seed_list=lambda: seeds)
    figs = sweep_report.plot(str(tmp_path), cfg, rows, table, "xi_x")
    assert (tmp_path / "learning_curves.png").exists() and (tmp_path / "final_cost.png").exists()
    for fig in figs:
        check_legends(fig)
        for ax in fig.axes:
            assert min(_band_lows(ax), default=0.0) >= 0


def test_fig1_shows_what_its_legend_names():
    ts = np.linspace(0.0, 20.0, 2001)
    far = np.where(ts < 3.0, 10.0 * np.sin(np.pi * ts / 3.0), 0.0)[:, None]  # a transient far out and back
    orbit = 0.4 * np.stack([np.cos(ts), np.sin(ts), 0.3 * np.sin(2 * ts)], 1)
    traj = orbit + far * np.array([1.0, -1.0, 0.5]) + np.array([0.0, 0.0, 0.0])
    traj[0] = (0.4, -0.2, 0.1)
    v = np.sum(traj ** 2, 1)
    fig = modulation.figure_1(None, "Fig. 1a: test", ts, traj, ts, v, (0.2, 0.01, 0.1), 0.1, "t > 10 s: the orbit")
    check_legends(fig)
    texts = " ".join(t.get_text() for t in fig.legends[0].get_texts())
    for word in ("obstacle", "start", "goal", "transient", "orbit", "leaves the view", "comes back"):
        assert word in texts, word


def _strict(text: str):
    def refuse(c):
        raise ValueError(f"not strict JSON: {c}")

    return json.loads(text, parse_constant=refuse)


def test_write_json_is_strict(tmp_path):
    obj = {"a": float("nan"), "b": [np.float32("inf"), np.array([1.0, np.nan]), -math.inf],
           "c": np.int64(3), "d": {"e": (np.float64(2.5), np.bool_(True))}, "f": "nan stays a word"}
    path = tmp_path / "m.json"
    report.write_json(str(path), obj)
    assert _strict(path.read_text()) == {"a": None, "b": [None, [1.0, None], None], "c": 3,
                                         "d": {"e": [2.5, True]}, "f": "nan stays a word"}
    with pytest.raises(ValueError):
        json.dumps({"x": float("nan")}, allow_nan=False)  # what strict_json keeps write_json from meeting
