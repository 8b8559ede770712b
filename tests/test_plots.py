"""The learning curve: what its panels show (no JAX)."""

import csv

import pytest

from telegate_jax import plots


def _write_run(run_dir, rows):
    run_dir.mkdir(parents=True, exist_ok=True)
    keys = ["update", "env_steps"] + [key for key, _, _ in plots.PANELS]
    with open(run_dir / "metrics.csv", "w", newline="") as f:
        w = csv.DictWriter(f, keys)
        w.writeheader()
        w.writerows(rows)


def _rows(failure_rates):
    return [{"update": i + 1, "env_steps": 655360 * (i + 1), "rollout/episode_length": 17.0 + i,
             "rollout/tracking_reward": 4.2, "error/body_pos": 0.075, "rollout/failure_rate": f}
            for i, f in enumerate(failure_rates)]


def test_learning_curve_shows_a_constant_share_on_the_unit_axis(tmp_path):
    # a share that is 1 but for float noise (as the GPU run's was) must not be autoscaled
    # into a plot of the noise with an offset like "1e-8+1"
    _write_run(tmp_path / "run", _rows([1.0, 1.0, 1.0 - 6e-8, 1.0]))
    fig = plots.learning_curve_figure([tmp_path / "run"])
    axes = fig.axes
    fig.canvas.draw()
    low, high = axes[3].get_ylim()
    assert low <= 0.0 and high >= 1.0
    assert all(ax.yaxis.get_offset_text().get_text() == "" for ax in axes)
    # the other panels keep their own scale: episode length 17..20, error in cm
    assert axes[0].get_ylim()[0] > 10.0
    assert axes[2].lines[0].get_ydata()[0] == pytest.approx(7.5)


def test_learning_curve_writes_png_and_names_a_missing_metrics_file(tmp_path):
    _write_run(tmp_path / "run", _rows([0.9, 0.8]))
    out = plots.learning_curve([tmp_path / "run"], tmp_path / "figs" / "curve.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(FileNotFoundError, match=str(tmp_path / "nothing" / "metrics.csv")):
        plots.learning_curve([tmp_path / "nothing"], tmp_path / "x.png")
