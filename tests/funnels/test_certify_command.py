"""``funnelgrasp certify``'s configuration and table (no Drake needed)."""

from __future__ import annotations

import numpy as np
import pytest

from funnelgrasp.experiments.certify import CertifyConfig, format_certify


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("kod", (-1.0,), r"kod must be positive values \[1/s\], got \(-1.0,\)"),
        ("samples", 0, "samples must be at least 1, got 0"),
        ("rounds", -1, "rounds must be at least 0, got -1"),
        ("funnel", "manipulate", "funnel must be one of"),
        ("dt", 0.0, "dt"),
        ("time_limit", 0.0, r"time_limit must be positive.*\[s\]"),
        ("memory_limit", -1.0, r"memory_limit must be positive.*\[GB\]"),
        ("angle_max", 2.0, r"angle_max must be in \(0, π/2\] rad, got 2.0"),
    ],
)
def test_bad_settings_are_refused_naming_the_argument(field, value, message):
    with pytest.raises(ValueError, match=message):
        CertifyConfig(**{field: value})


def _row(P: np.ndarray, rho: float, holds: bool = True) -> dict:
    return {
        "K_od": 200.0,
        "certificate": {
            "holds": holds,
            "rho": rho,
            "ball_radius": float(np.sqrt(rho / np.linalg.eigvalsh(P)[-1])),
            "P": P.tolist(),
            "box": {"delta_max_rad": 0.01},
        },
        "crosscheck": {"converged": 10, "samples": 10},
        "sampled_level": {
            "rho": 3.0,
            "ball_radius": 1.0,
            "refutation": {"refuted": True, "largest_rate_found": 12.5},
        },
        "montecarlo_radius": 96.6,
    }


def test_the_table_gives_each_ball_from_the_stored_matrix():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(10, 10))
    P = a @ a.T + np.eye(10)
    table = format_certify({"rows": [_row(P, 0.5), _row(P, 0.0, holds=False)]})
    lines = table.splitlines()
    assert len(lines) == 4
    cells = [c.strip() for c in lines[2].strip("|").split("|")]
    assert len(cells) == lines[0].count("|") - 1  # no stray column separators
    observer = float(cells[3])
    # the observer-error ball lies in the level set, and touches its boundary
    block = P[4:8, 4:8]
    top = np.linalg.eigh(block)[1][:, -1]
    w = np.zeros(10)
    w[4:8] = observer * top
    assert w @ P @ w == pytest.approx(0.5, rel=1e-2)
    assert "yes (V̇ = 12.5 > 0 found)" in lines[2]
    assert "no proof" in lines[3]
