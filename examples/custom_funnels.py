"""Compose a custom funnel sequence with a funnel of your own, verify it, and run it.

    python examples/custom_funnels.py [--out results/examples]

The user-made funnel, ``creep``, replaces the grasp's approach: the same GAC,
closing at half the approach's designed speed, on a narrower domain (slower
entry). It is not measured, so its evidence says so (a proposal) and it takes
the margins of the approach it replaces (the same controller in the same
regime; the grasp's funnels carry theirs, measured for the default sensors).
``verify()`` checks that each goal lies in the next domain, and in its own,
with the margins; if it fails, the script stops with exit status 1. The
supervisor then runs the full task on one unknown object and the figure shows
which funnel ran when.
"""

import argparse
import sys
from pathlib import Path

from funnelgrasp.controllers import GraspApproachController, GraspControllers
from funnelgrasp.experiments.demo import GraspTrace, record
from funnelgrasp.experiments.evaluate import make_env, run_episode
from funnelgrasp.experiments.plots import plot_grasp
from funnelgrasp.funnels import PROPOSAL, Box, Funnel, grasp_funnels
from funnelgrasp.plant import FingerModel
from funnelgrasp.supervisors import FunnelSupervisor

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--out", default="results/examples", help="output folder")
parser.add_argument("--seed", type=int, default=2, help="the unknown object's seed")
args = parser.parse_args()

# -- the composition: a dozen lines ---------------------------------------------------
preshape, approach, hold, stabilize, manipulate = grasp_funnels()
closed_pose = FingerModel().static_equilibrium(2.6)  # the rest pose of 2.6 N of tension
speed = 0.5 * GraspControllers().close_speed  # half the designed close [rad/s]
creep = Funnel(
    "creep",
    domain=Box({**approach.domain.bounds, "speed": (0.0, 1.5)}),
    goal=approach.goal,
    make=lambda obs, estimate: GraspApproachController(
        target=closed_pose, speed=speed, action_mode="tendon"
    ),
    evidence={**PROPOSAL, "margin": approach.evidence["margin"]},
)
supervisor = FunnelSupervisor([preshape, creep, hold, stabilize, manipulate])
report = supervisor.verify()
print(report)
if not report.ok:
    sys.exit("the composition does not verify: not running it")
# ---------------------------------------------------------------------------------------

env = make_env("full")
trace = GraspTrace()
episode = run_episode(env, supervisor, args.seed, record(env, supervisor, trace, False))
for switch in supervisor.switches:
    print(f"{switch.time:6.3f} s  {switch.source or '-':>10} -> {switch.destination}")
print(f"{episode['termination_reason']} after {episode['duration']:.2f} s")
path = plot_grasp(
    trace.arrays(),
    episode["switches"],
    Path(args.out) / "custom_funnels.png",
    title=f"preshape, creep (user-made), hold, stabilize, manipulate; seed {args.seed}",
)
print(f"figure: {path}")
