"""Simulate the finger under a tendon-tension step and plot it (runs in seconds).

    python examples/tendon_step.py [--out results/examples]

The finger starts at rest at its springs' rest angles; at t = 0.1 s the tendon
tension steps from 0 to 1.5 N. It settles where the springs balance the tendon,
``K (q* − q_rest) = J_aᵀ F_a``; the script prints that prediction beside the
simulated end pose.
"""

import argparse
from pathlib import Path

from funnelgrasp.experiments.plots import plot_response
from funnelgrasp.plant import FingerPlant
from funnelgrasp.sim import OpenLoopController, simulate

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--out", default="results/examples", help="output folder")
args = parser.parse_args()

plant = FingerPlant()  # Table II finger, no object
tension = 1.5  # [N]
step = OpenLoopController(lambda t: tension if t >= 0.1 else 0.0, action_mode="tendon")
result = simulate(plant, step, x0=[*plant.params.q_rest, 0.0, 0.0], duration=3.0)

predicted = plant.model.static_equilibrium(tension)
print(f"{result.message}")
print(f"final q     = {result.q[-1].round(5)} rad")
print(f"predicted q* = {predicted.round(5)} rad  (K (q* - q_rest) = J_a^T F_a)")
path = plot_response(
    result,
    Path(args.out) / "tendon_step.png",
    title=f"tendon step 0 -> {tension} N at t = 0.1 s",
)
result.save(Path(args.out) / "tendon_step.npz")
print(f"plot written to {path}")
