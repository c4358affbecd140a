"""A controller law and a state machine of your own, on the same fast path as the built-ins.

    python examples/custom_controller.py [--out results/examples] [--episodes 20]

1. **A law** (``squeeze``): a PI on the measured force, in tension — the
   tension rises with ``F_ref − F`` (proportional and integral) and a little
   damping on the velocity estimate. It is a numba function over one row with
   the fixed signature of :mod:`funnelgrasp.controllers.kernel`, its gains as
   data, registered by name (``register_law``), and a ``PIDController``
   subclass that says which gains and references it starts with. The
   observer, the tendon's map, the anti-windup and the handover are the
   library's; a row runs compiled, alone or in a batch of many.
2. **The law in the grasp**: the supervisor with ``squeeze`` in the
   stabilization's place (its domain, goal and margins; its evidence a
   proposal until ``funnelgrasp funnels`` measures it).
3. **A state machine of your own** (``MyEvents``): a ``SwitchingPolicy``
   whose rule is a plain Python ``decide`` — it runs one row at a time, and the
   runner says so.
4. **One comparison** of both with the built-ins on the same seeds
   (``run_compare``, the command's ``--policy NAME=module:attribute``), and
   which code path each ran on.

Compiling ``squeeze`` costs about a second the first time (numba caches it
beside this file); the library's wrappers around a law compile once per
process (about 0.2 s each).
"""

import argparse
import json
from pathlib import Path

import numba
import numpy as np

from funnelgrasp.controllers import kernel
from funnelgrasp.controllers.base import PIDController
from funnelgrasp.funnels import PROPOSAL, Funnel, grasp_funnels
from funnelgrasp.supervisors import FunnelSupervisor, SwitchingPolicy


# -- 1. the law: one row, the kernel's signature ---------------------------------------
@numba.njit(cache=True)
def squeeze_feedback(t, q_p, q_d, v_p, v_d, force, gains, memory, model):
    """Feedback torque and integrator rate [N·m, N·m/s] of a PI on the force, in tension."""
    error = memory[0] - force  # F_ref − F [N]
    tension = gains[0] * error  # k_p [N/N]
    rate = gains[1] * error  # k_i [N/(N·s)]
    r_p, r_d = model[kernel.M_TENDON_P], model[kernel.M_TENDON_D]
    return (
        tension * r_p - gains[2] * v_p,
        tension * r_d - gains[2] * v_d,
        rate * r_p,
        rate * r_d,
    )


@numba.njit(cache=True)
def squeeze_start(t, q_p, q_d, force, references, gains, memory, model):
    """The start: remember ``F_ref`` (the first reference)."""
    memory[0] = references[0]


SQUEEZE = kernel.register_law(
    "squeeze",
    squeeze_feedback,
    squeeze_start,
    gains=("k_p", "k_i", "k_d"),
    memory=("force_reference",),
)


class SqueezeController(PIDController):
    """The ``squeeze`` law with its gains, tendon mode, the observer, a filtered force."""

    law = SQUEEZE

    def __init__(self, force_reference, k_p=1.5, k_i=25.0, k_d=0.005):
        super().__init__(
            None, "observer", "tendon", None, 1.0, force_time_constant=0.05
        )
        self.force_reference = float(force_reference)
        self.gains = {"k_p": k_p, "k_i": k_i, "k_d": k_d}

    def law_gains(self):
        return self.gains

    def references(self, measurement):
        out = super().references(measurement)
        out[:, 0] = self.force_reference
        return out


# -- 2. the law in the grasp ----------------------------------------------------------
def squeeze_supervisor(settings=None):
    """The grasp's funnels with ``squeeze`` as the stabilization (a policy factory)."""
    preshape, approach, hold, stabilize, manipulate = grasp_funnels()
    squeeze = Funnel(
        "squeeze",
        domain=stabilize.domain,
        goal=stabilize.goal,
        make=lambda obs, estimate: SqueezeController(force_reference=float(obs[3])),
        evidence={**PROPOSAL, "margin": stabilize.evidence["margin"]},
    )
    return FunnelSupervisor([preshape, approach, hold, squeeze, manipulate])


# -- 3. a state machine of your own ------------------------------------------------------
class MyEvents(SwitchingPolicy):
    """Preshape; close at 0.4 s; squeeze at the first measured touch; manipulate when asked."""

    def decide(self, t, estimate, measurement, active):
        force, manipulating = estimate[3], estimate[7]
        if active == "":
            return "preshape", "start"
        if active == "preshape" and t >= 0.4:
            return "close", "timetable"
        if active == "close" and force > 0.15:
            return "stabilize", "touch measured"
        if active == "stabilize" and manipulating > 0.5:
            return "manipulate", "the task asks for manipulation"
        return None


def my_events(settings=None):
    """A policy factory: the state machine."""
    return MyEvents()


if __name__ == "__main__":
    from funnelgrasp.experiments.compare import CompareConfig, run_compare

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="results/examples", help="output folder")
    parser.add_argument("--episodes", type=int, default=20, help="episodes per row")
    args = parser.parse_args()

    report = squeeze_supervisor().verify()
    print(report)
    this = Path(__file__).resolve()
    config = CompareConfig(
        task="full",
        episodes=args.episodes,
        conditions=("default",),
        policies={
            "squeeze-supervisor": f"{this}:squeeze_supervisor",
            "my-events": f"{this}:my_events",
        },
        jobs=1,
    )
    out = Path(args.out) / "custom_controller"
    result = run_compare(config, out, overwrite=True)
    print((out / "compare.md").read_text())
    print("which code ran each row:")
    for name in config.controllers():
        evaluation = json.loads((out / "default" / name / "evaluate.json").read_text())
        path = evaluation["per_episode"][0]["path"]
        laws = ", ".join(
            f"{law} ({'compiled' if c else 'Python'})"
            for law, c in path["laws"].items()
        )
        print(f"  {name:<20} {'compiled' if path['compiled'] else 'Python':<9} "
              f"rule {path.get('rule', '-')}; laws {laws}")  # fmt: skip
    figure = Path(args.out) / "custom_controller.png"
    figure.write_bytes((out / "compare.png").read_bytes())
    success = {
        name: result["table"]["default"][name]["success_rate"]
        for name in config.controllers()
    }
    print("success:", {k: f"{100 * v:.0f} %" for k, v in success.items()})
    print(f"figure: {figure}")
    assert np.isfinite(list(success.values())).all()
