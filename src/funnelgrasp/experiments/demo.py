"""The main job: the finger closes on a randomly drawn object it does not know.

Until the funnel supervisor exists (issue 6) the demo drives the tendon with a
smooth open-loop ramp; it already shows the whole pipeline: an unknown object
drawn from a seed, noisy encoders and force sensor, batched RK4 with
zero-order hold, and a result saved with the configuration that produced it.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from funnelgrasp.plant import DiskObject, FingerPlant, ForceSensor, GaussianNoise
from funnelgrasp.sim import OpenLoopController, simulate

__all__ = ["draw_object", "run_demo", "tension_ramp"]

#: [N] the measured force that counts as touching
CONTACT_THRESHOLD = 0.05


def draw_object(rng: np.random.Generator) -> DiskObject:
    """A disk somewhere across the fingertip's closing path, with random material."""
    return DiskObject(
        center=(rng.uniform(-0.04, 0.0), rng.uniform(0.165, 0.185)),
        radius=rng.uniform(0.015, 0.03),
        contact_stiffness=rng.uniform(5e3, 5e4),
        contact_damping=rng.uniform(1.0, 10.0),
        friction=rng.uniform(0.3, 0.9),
    )


def tension_ramp(peak: float, duration: float):
    """A minimum-jerk rise of the tendon tension from 0 to ``peak`` [N] over ``duration`` [s]."""

    def tension(t: float) -> float:
        s = min(max(t / duration, 0.0), 1.0)
        return peak * (10 * s**3 - 15 * s**4 + 6 * s**5)

    return tension


def run_demo(out: str | Path, seed: int = 0, duration: float = 2.0) -> dict[str, Any]:
    """Simulate, save ``demo.json``, ``demo.npz`` (and ``demo.png``), return the summary."""
    rng = np.random.default_rng(seed)
    plant = FingerPlant(obj=draw_object(rng))
    peak = 2.5
    result = simulate(
        plant,
        OpenLoopController(tension_ramp(peak, 1.0)),
        x0=[*plant.params.q_rest, 0.0, 0.0],
        duration=duration,
        control_dt=1e-3,
        noise=GaussianNoise(std=1e-3),
        sensor=ForceSensor(noise_std=0.01),
        seed=seed,
    )
    touching = np.flatnonzero(result.measured_contact_force > CONTACT_THRESHOLD)
    summary = {
        "seed": seed,
        "success": result.success,
        "message": result.message,
        "time_to_contact": float(result.time[touching[0]]) if touching.size else None,
        "peak_contact_force": float(np.nanmax(result.contact_force)),
        "final_contact_force": float(result.contact_force[-1]),
        "final_q": result.q[-1].tolist(),
        "config": {
            **result.config,
            "tension_peak": peak,
            "ramp_duration": 1.0,
            "contact_threshold": CONTACT_THRESHOLD,
        },
    }
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    result.save(out / "demo.npz")
    (out / "demo.json").write_text(json.dumps(summary, indent=2))
    try:
        from funnelgrasp.experiments.plots import plot_response

        plot_response(result, out / "demo.png", title=f"demo, seed {seed}")
    except ImportError:  # the plot extra is optional
        pass
    return summary
