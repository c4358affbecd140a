"""The comparison's configuration and figures: what a task has, and only that."""

from __future__ import annotations

import pytest

from funnelgrasp.experiments.compare import CONDITIONS, CompareConfig
from funnelgrasp.experiments.evaluate import METRICS


def test_the_conditions_are_the_ones_the_task_has() -> None:
    """The pushes come in the stabilize and manipulate phases: an approach has none."""
    assert CompareConfig(task="full").conditions == tuple(CONDITIONS)
    assert "pushes" not in CompareConfig(task="approach").conditions
    with pytest.raises(
        ValueError, match=r"conditions must not hold 'pushes'.*approach"
    ):
        CompareConfig(task="approach", conditions=("default", "pushes"))


def _table(metrics: dict[str, float | None]) -> dict:
    row = {
        "success_rate": 0.5,
        "metrics": {
            m: {"mean": metrics.get(m), "std": 0.0 if metrics.get(m) else None}
            for m in METRICS
        },
    }
    return {"default": {"supervisor": row, "events": row}}


def test_compare_png_has_a_panel_for_each_metric_the_task_has() -> None:
    pytest.importorskip("matplotlib")
    from funnelgrasp.experiments.plots import compare_metrics

    approach = {m: 1.0 for m in METRICS if m != "manipulation_error"}
    approach["steady_force_error"] = None  # an approach task never stabilises
    assert compare_metrics(_table(approach), "default") == [
        m for m in METRICS if m not in ("manipulation_error", "steady_force_error")
    ]


def test_each_learning_curve_has_its_own_range_of_steps() -> None:
    """A short run beside SAC's long one is not squeezed into its first pixels."""
    pytest.importorskip("matplotlib")
    import matplotlib.pyplot as plt

    from funnelgrasp.experiments.plots import learning_curve_figure

    curves = {
        "ppo": {"eval_timesteps": [1e3, 2e3, 3e3], "success_rate": [0, 0.5, 1],
                "mean_return": [0, 1, 2], "seconds": 10.0},
        "sac": {"eval_timesteps": [1e5, 5e5, 1e6], "success_rate": [0, 0.2, 0.4],
                "mean_return": [0, 1, 1], "seconds": 900.0},
    }  # fmt: skip
    result = {
        "learning_curves": curves,
        "table": _table({m: 1.0 for m in METRICS}),
        "config": {"task": "full"},
    }
    fig, axes = learning_curve_figure(result)
    assert axes.shape == (2, 2)
    assert axes[0, 0].get_xlim()[1] < 1e4  # ppo's own steps
    assert axes[0, 1].get_xlim()[1] > 9e5  # sac's
    plt.close(fig)
