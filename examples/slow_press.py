"""How much force can the finger hold on an object at all? A slow press, seed by seed.

    python examples/slow_press.py [--out results/examples] [--seeds 13 23 110 170]

The full task's stabilization must hold ``|F - F_ref| <= max(0.05 N, 10 %)`` for
0.2 s. On some objects (a high ``F_ref`` on a soft slide) the fingertip slides
along the object as the force rises and the finger curls into its joint limit
before the force reaches that band. This script asks whether any pressing could
get there: the supervisor runs the full task with the stabilization's
reference raised slowly (``--rate``, N/s, quasi-static) towards ``--ceiling``
and the task's own reference set out of reach, so that the press goes on until
the finger slides off. It prints, for each seed, the largest force the press
reached and the largest force it held within 10 % for 0.2 s, against the band
the task asks for, and writes the force traces (figure) and the numbers with
their configuration (JSON).

This is a simulation of one strategy (pressing ever harder, quasi-statically),
not a proof that no strategy could hold the band: where the peak stays under the
band's floor, no slower or faster press of this controller enters the band, and
the statics agree (a single tendon's fingertip force points about 60 degrees off
the contact normal at the touch, outside the friction cone at these forces).
"""

import argparse
import json
from pathlib import Path

import numpy as np

from funnelgrasp.controllers import GraspControllers
from funnelgrasp.experiments.evaluate import make_env
from funnelgrasp.supervisors import FunnelSupervisor
from funnelgrasp.tasks import OBS_FORCE_REFERENCE

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--out", default="results/examples", help="output folder")
parser.add_argument(
    "--seeds",
    type=int,
    nargs="+",
    default=[13, 23, 110, 170],
    help="the full task's seeds (their objects and references)",
)
parser.add_argument("--rate", type=float, default=0.25, help="press rate [N/s]")
parser.add_argument("--ceiling", type=float, default=1.2, help="press ceiling [N]")
args = parser.parse_args()

DWELL = 200  # the task's 0.2 s of holding, in 1 ms control periods
UNREACHABLE = 3.0  # [N] a task reference no press reaches, so the episode goes on


class SlowPress(GraspControllers):
    """The grasp's controllers, with a stabilization that presses slowly up to ``--ceiling``."""

    def stabilize_controller(self, obs):
        """The one change: a slow press towards ``--ceiling``."""
        return self._force_controller(args.ceiling, (args.rate, 1.0))


def press(seed: int) -> dict:
    """One seed's press: its ``F_ref``, the forces reached and held, the trace."""
    env = make_env("full")
    obs, _ = env.reset(seed=seed)
    force_reference = float(obs[OBS_FORCE_REFERENCE])  # the task's, noise-free
    band = (
        force_reference - max(0.05, 0.1 * force_reference),
        force_reference + max(0.05, 0.1 * force_reference),
    )
    # the same seed draws the same object; only the task's reference moves out of reach
    obs, _ = env.reset(seed=seed, options={"force_reference": UNREACHABLE})
    controllers = SlowPress()
    supervisor = FunnelSupervisor(controllers=controllers)
    forces, start = [], True
    while True:
        action, _ = supervisor.predict(obs, episode_start=start)
        start = False
        obs, _, terminated, truncated, info = env.step(action)
        if supervisor.active == "stabilize":
            forces.append(info["contact_force"])
        if terminated or truncated:
            break
    forces = np.asarray(forces)
    held = 0.0  # the largest f with a 0.2 s window inside [0.9 f, 1.1 f]
    entered = False  # a 0.2 s window inside the task's band
    if len(forces) >= DWELL:
        windows = np.lib.stride_tricks.sliding_window_view(forces, DWELL)
        low, high = windows.max(axis=1) / 1.1, windows.min(axis=1) / 0.9
        held = float(high[high >= low].max(initial=0.0))
        entered = bool(
            np.any((windows.min(axis=1) >= band[0]) & (windows.max(axis=1) <= band[1]))
        )
    return {
        "seed": seed,
        "force_reference": force_reference,
        "band": list(band),
        "peak_force": float(forces.max(initial=0.0)),
        "held_force": held,
        "band_held": entered,
        "end": info["termination_reason"],
        "forces": forces.tolist(),
    }


presses = [press(seed) for seed in args.seeds]
print(f"slow press at {args.rate} N/s up to {args.ceiling} N (the full task's objects)")
print(
    f"{'seed':>5} {'F_ref [N]':>10} {'band floor':>11} {'peak [N]':>9} "
    f"{'held [N]':>9}  band held  end"
)
for p in presses:
    print(
        f"{p['seed']:>5} {p['force_reference']:>10.3f} {p['band'][0]:>11.3f} "
        f"{p['peak_force']:>9.3f} {p['held_force']:>9.3f}  "
        f"{'yes' if p['band_held'] else 'NO':>9}  {p['end']}"
    )

out = Path(args.out)
out.mkdir(parents=True, exist_ok=True)
result = {
    "config": {
        "rate": args.rate,
        "ceiling": args.ceiling,
        "task": "full",
        "sensors": "default",
        "dwell_s": DWELL * 1e-3,
    },
    "presses": presses,
}
(out / "slow_press.json").write_text(json.dumps(result, indent=1))

import matplotlib  # noqa: E402 - only for the figure

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

figure, axes = plt.subplots(
    len(presses), 1, figsize=(7, 1.8 * len(presses)), sharex=True, squeeze=False
)
for axis, p in zip(axes[:, 0], presses, strict=True):
    time = np.arange(len(p["forces"])) * 1e-3
    axis.axhspan(*p["band"], color="tab:green", alpha=0.2, label="task's band")
    axis.plot(time, p["forces"], color="k", lw=1, label="contact force")
    axis.set_ylabel("F [N]")
    axis.set_title(
        f"seed {p['seed']}: F_ref {p['force_reference']:.3f} N, "
        f"peak {p['peak_force']:.3f} N, ends by {p['end']}",
        fontsize=9,
    )
axes[0, 0].legend(loc="upper left", fontsize=8)
axes[-1, 0].set_xlabel("time in the stabilization [s]")
figure.tight_layout()
figure.savefig(out / "slow_press.png", dpi=110)
print(f"figure: {out / 'slow_press.png'}; numbers: {out / 'slow_press.json'}")
