"""The learning curve: what its panels show (no JAX)."""

import csv
import math

import pytest

from telegate_jax import plots


def _write_run(run_dir, rows):
    run_dir.mkdir(parents=True, exist_ok=True)
    keys = list(rows[0])
    with open(run_dir / "metrics.csv", "w", newline="") as f:
        w = csv.DictWriter(f, keys)
        w.writeheader()
        w.writerows(rows)


def _rows(failure_rates, sr_every=0):
    rows = []
    for i, f in enumerate(failure_rates):
        sr = 0.25 * (i + 1) if sr_every and (i + 1) % sr_every == 0 else float("nan")
        rows.append({"update": i + 1, "env_steps": 655360 * (i + 1), "rollout/episode_length": 17.0 + i,
                     "rollout/tracking_reward": 4.2, "error/body_pos": 0.075, "rollout/failure_rate": f,
                     "eval/sr": sr, "time/wall_min": 2.0 + 0.5 * i})
    return rows


def _axis(fig, title):
    (ax,) = [a for a in fig.axes if a.get_title().startswith(title)]
    return ax


def test_learning_curve_shows_a_constant_share_on_the_unit_axis(tmp_path):
    # a share that is 1 but for float noise (as the GPU run's was) must not be autoscaled
    # into a plot of the noise with an offset like "1e-8+1"
    _write_run(tmp_path / "run", _rows([1.0, 1.0, 1.0 - 6e-8, 1.0]))
    fig = plots.learning_curve_figure([tmp_path / "run"])
    fig.canvas.draw()
    low, high = _axis(fig, "share of ended episodes").get_ylim()
    assert low <= 0.0 and high >= 1.0
    assert all(ax.yaxis.get_offset_text().get_text() == "" for ax in fig.axes)
    # the other panels keep their own scale: episode length 17..20, error in cm
    assert _axis(fig, "episode length").get_ylim()[0] > 10.0
    assert _axis(fig, "tracked-body error").lines[0].get_ydata()[0] == pytest.approx(7.5)


def test_success_rate_panels_plot_the_evaluated_updates_against_steps_and_minutes(tmp_path):
    _write_run(tmp_path / "run", _rows([0.9] * 6, sr_every=2))   # SR at updates 2, 4, 6
    fig = plots.learning_curve_figure([tmp_path / "run"])
    by_steps = _axis(fig, "success rate, in-training").lines[0]
    assert list(by_steps.get_xdata()) == pytest.approx([655360 * u / 1e6 for u in (2, 4, 6)])
    assert list(by_steps.get_ydata()) == pytest.approx([50.0, 100.0, 150.0])
    by_minutes = _axis(fig, "success rate (%) against wall-clock").lines[0]
    assert list(by_minutes.get_xdata()) == pytest.approx([2.5, 3.5, 4.5])
    # the top axis of the steps panel reads the run's wall-clock minutes
    (top,) = _axis(fig, "success rate, in-training").child_axes
    assert "wall-clock minutes" in top.get_xlabel()
    steps_m = 655360 * 3 / 1e6
    assert float(plots._interp(steps_m, [655360 * u / 1e6 for u in range(1, 7)],
                               [2.0 + 0.5 * i for i in range(6)])) == pytest.approx(3.0)
    assert not any(math.isnan(y) for y in by_minutes.get_ydata())


def test_runs_without_an_evaluation_say_so_in_the_success_rate_panels(tmp_path):
    _write_run(tmp_path / "run", _rows([0.9] * 6))              # eval_every=0: SR all nan
    fig = plots.learning_curve_figure([tmp_path / "run"])
    for title in ("success rate, in-training", "success rate (%) against wall-clock"):
        ax = _axis(fig, title)
        assert not ax.lines and not ax.child_axes               # no minutes axis on nothing
        assert any("no in-training evaluation" in t.get_text() for t in ax.texts)
    # a run with evaluations keeps its panels free of the note
    _write_run(tmp_path / "evaluated", _rows([0.9] * 6, sr_every=2))
    fig = plots.learning_curve_figure([tmp_path / "evaluated"])
    assert not _axis(fig, "success rate, in-training").texts


def test_a_single_run_s_categories_get_their_own_success_rate_lines(tmp_path):
    rows = _rows([0.9] * 4, sr_every=2)
    for r in rows:
        r["eval/sr/walk"] = 1.0 if math.isfinite(r["eval/sr"]) else float("nan")
        r["eval/sr/run"] = 0.5 * r["eval/sr"]
    _write_run(tmp_path / "a", rows)
    fig = plots.learning_curve_figure([tmp_path / "a"])
    lines = {ln.get_label(): ln for ln in _axis(fig, "success rate (%) against wall-clock").lines}
    assert set(lines) == {"a", "walk", "run"}
    assert list(lines["walk"].get_ydata()) == pytest.approx([100.0, 100.0])
    assert list(lines["run"].get_ydata()) == pytest.approx([25.0, 50.0])
    assert list(lines["run"].get_xdata()) == pytest.approx([2.5, 3.5])
    # two runs side by side: only their overall lines
    _write_run(tmp_path / "b", rows)
    fig = plots.learning_curve_figure([tmp_path / "a", tmp_path / "b"])
    minutes = _axis(fig, "success rate (%) against wall-clock")
    assert [ln.get_label() for ln in minutes.lines] == ["a", "b"]


def test_the_top_minutes_axis_has_ticks_only_within_the_first_run_s_minutes(tmp_path):
    # a second run twice as long in env steps widens the steps axis; the first run's minutes
    # (2.0-4.5) must not be labelled beyond its own end by extrapolation
    _write_run(tmp_path / "short", _rows([0.9] * 6, sr_every=2))
    _write_run(tmp_path / "long", _rows([0.9] * 12, sr_every=2))
    fig = plots.learning_curve_figure([tmp_path / "short", tmp_path / "long"])
    fig.canvas.draw()
    (top,) = _axis(fig, "success rate, in-training").child_axes
    ticks = list(top.get_xticks())
    assert ticks and min(ticks) >= 2.0 and max(ticks) <= 4.5
    assert "(short)" in top.get_xlabel()


def test_learning_curve_writes_png_and_names_a_missing_metrics_file(tmp_path):
    _write_run(tmp_path / "run", _rows([0.9, 0.8]))
    out = plots.learning_curve([tmp_path / "run"], tmp_path / "figs" / "curve.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(FileNotFoundError, match=str(tmp_path / "nothing" / "metrics.csv")):
        plots.learning_curve([tmp_path / "nothing"], tmp_path / "x.png")


def test_compare_puts_runs_side_by_side_at_their_evaluated_updates(tmp_path, capsys):
    """Two runs (a folder and a bare metrics CSV) evaluated at different updates: each
    table column is an update either evaluated, '-' where a run did not, and the medians
    are the rows' own from `since` on."""
    a = _rows([0.9] * 6, sr_every=2)                 # SR 0.5, 1.0, 1.5 at updates 2, 4, 6
    for i, r in enumerate(a):
        r.update({"eval/mpjpe_mm": 40.0 + i, "time/update_s": 1.0 + i, "opt/learning_rate": 1e-3,
                  "ppo/approx_kl": 0.01, "ppo/clip_fraction": 0.2, "policy/std": 0.3})
    _write_run(tmp_path / "two_epochs", a)
    b = _rows([0.9] * 3, sr_every=3)                 # SR 0.75 at update 3, no other columns
    _write_run(tmp_path / "b", b)
    csv_path = tmp_path / "three_epochs.csv"
    (tmp_path / "b" / "metrics.csv").rename(csv_path)
    text = plots.compare_tables([tmp_path / "two_epochs", csv_path], since=3)
    lines = text.splitlines()
    assert lines[0] == "| update | 2 | 3 | 4 | 6 |"
    assert "| SR (%), two_epochs | 50.0 | - | 100.0 | 150.0 |" in lines
    assert "| SR (%), three_epochs | - | 75.0 | - | - |" in lines
    assert "| E_mpjpe (mm), two_epochs | 41.0 | - | 43.0 | 45.0 |" in lines
    assert "| E_mpjpe (mm), three_epochs | - | - | - | - |" in lines     # no such column
    assert "| minutes, two_epochs | 2.5 | - | 3.5 | 4.5 |" in lines
    # updates 3..6 of run a: time/update_s 3, 4, 5, 6 (median 4.5); body error 7.5 cm
    assert "| two_epochs | 6 | 4.50 | 1.00e-03 | 0.0100 | 0.200 | 0.300 | 7.50 | 1.00e-03 |" in lines
    assert "| three_epochs | 3 | - | - | - | - | - | 7.50 | - |" in lines
    assert plots.compare_tables([tmp_path / "two_epochs"], every=4).splitlines()[0] == "| update | 4 |"
    # the CLI: a run without any evaluation, or with no metrics, is a one-line error
    _write_run(tmp_path / "none", _rows([0.9, 0.8]))
    assert plots.main(["compare", str(tmp_path / "none")]) == 2
    assert "no in-training evaluation" in capsys.readouterr().err
    assert plots.main(["compare", str(tmp_path / "missing")]) == 2
    assert str(tmp_path / "missing" / "metrics.csv") in capsys.readouterr().err
    assert plots.main(["compare", str(tmp_path / "two_epochs"), "--every", "2"]) == 0
    assert "| update | 2 | 4 | 6 |" in capsys.readouterr().out


def test_compare_reports_the_peak_learning_rate_over_every_update(tmp_path):
    # a rate that ran to its cap early and came back: invisible in the medians from update
    # 3 on, it is the peak column's
    rows = _rows([0.9] * 6, sr_every=2)
    for r, lr in zip(rows, [1e-3, 1e-2, 2e-3, 1e-3, 1e-3, 1e-3], strict=True):
        r["opt/learning_rate"] = lr
    _write_run(tmp_path / "ran_away", rows)
    (line,) = [ln for ln in plots.compare_tables([tmp_path / "ran_away"], since=3).splitlines()
               if ln.startswith("| ran_away |")]
    cells = [c.strip() for c in line.strip("|").split("|")]
    assert cells[3] == "1.00e-03" and cells[-1] == "1.00e-02"


def test_the_optimiser_figure_plots_each_run_s_figures_on_log_axes_with_the_guides(tmp_path):
    rows = _rows([0.9] * 4)
    for i, r in enumerate(rows):
        r.update({"opt/learning_rate": 1e-3 * 1.5 ** i, "ppo/approx_kl": 0.004,
                  "loss/value": 0.1 * (i + 1), "opt/grad_norm": float("nan") if i == 0 else 2.0})
    _write_run(tmp_path / "a", rows)
    _write_run(tmp_path / "b", rows[:2])
    fig = plots.optimiser_figure([tmp_path / "a", tmp_path / "b"], lr_max=3e-3, desired_kl=0.01)
    lr = _axis(fig, "learning rate")
    assert lr.get_yscale() == "log"
    a_line, b_line, cap = lr.lines
    assert list(a_line.get_xdata()) == [1, 2, 3, 4]
    assert list(a_line.get_ydata()) == pytest.approx([1e-3, 1.5e-3, 2.25e-3, 3.375e-3])
    assert len(b_line.get_xdata()) == 2 and list(cap.get_ydata()) == [3e-3, 3e-3]
    assert [ln.get_label() for ln in _axis(fig, "KL").lines] == ["a", "b", "target"]
    # a missing value (nan) is left out, not drawn as a gap at 0 on a log axis
    assert list(_axis(fig, "gradient norm").lines[0].get_xdata()) == [2, 3, 4]
    out = tmp_path / "opt.png"
    assert plots.main(["optimiser", str(tmp_path / "a"), "--out", str(out), "--lr-max", "3e-3"]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert plots.main(["optimiser", str(tmp_path / "missing"), "--out", str(out)]) == 2
