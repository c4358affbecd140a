"""The funnel supervisor: verify(), the run-time rules, chatter, and the grasp on fixed seeds."""

from __future__ import annotations

import itertools
import math

import gymnasium as gym
import numpy as np
import pytest

import funnelgrasp  # noqa: F401  (registers the env)
from funnelgrasp.funnels import FEATURES, Box, Funnel, GraspEstimator, grasp_funnels
from funnelgrasp.plant.sensors import default_sensors
from funnelgrasp.supervisors import FunnelSupervisor
from funnelgrasp.supervisors.supervisor import PROPOSED_MARGIN


def _env(noise_scale: float = 1.0) -> gym.Env:
    joints, sensor = default_sensors(noise_scale)
    return gym.make(
        "UnderactuatedFinger-v0",
        task="full",
        observation_noise=joints,
        force_sensor=sensor,
    )


def _run(supervisor: FunnelSupervisor, env: gym.Env, seed: int, check=None) -> dict:
    obs, info = env.reset(seed=seed)
    start = True
    while True:
        action, _ = supervisor.predict(obs, episode_start=start)
        start = False
        if check is not None:
            check(supervisor)
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            return info


# -- verify ------------------------------------------------------------------------
@pytest.mark.parametrize("noise_scale", [1.0, 10.0])
def test_the_grasp_chain_verifies_with_the_measured_margins(noise_scale) -> None:
    """Both stored sensor settings: every handover and every goal, with their margins."""
    supervisor = FunnelSupervisor(sensors=default_sensors(noise_scale))
    report = supervisor.verify(samples=500, seed=1)
    assert report.ok, str(report)
    names = ["preshape", "approach", "hold", "stabilize", "manipulate"]
    assert [(r.kind, r.source, r.destination) for r in report.relations] == [
        *(("prepares", a, b) for a, b in itertools.pairwise(names)),
        *(("keeps", a, a) for a in names),
    ]
    assert all(r.slack >= 0 and r.inside == r.samples == 500 for r in report.relations)
    # the margins are the stored evidence's, per funnel, and they follow the sensors
    assert report.margin == {f.name: f.evidence["margin"] for f in supervisor.funnels}


def test_verify_names_the_relation_that_fails_and_why() -> None:
    """A goal that reaches forces the next domain does not take: the report says so."""
    preshape, approach, hold, stabilize, manipulate = grasp_funnels()
    hard_press = Funnel(
        "hard-press",
        domain=Box({"force": (0.05, 3.0)}),
        # forces beyond manipulate's domain (2.9 N less twice the margin)
        goal=Box(
            {"force": (2.0, 2.95), "speed": (0.0, 0.3), "manipulating": (1.0, 1.0)}
        ),
        make=stabilize.make,
    )
    chain = [preshape, approach, hold, hard_press, manipulate]
    report = FunnelSupervisor(chain, margin=PROPOSED_MARGIN).verify(200)
    assert not report.ok
    assert [(r.source, r.destination) for r in report.failing] == [
        ("hard-press", "manipulate")
    ]
    relation = report.failing[0]
    assert relation.tightest == "force"
    assert relation.slack == pytest.approx(2.9 - 0.06 - 2.95)  # exact, not sampled
    assert relation.counterexample["force"] == pytest.approx(2.95)
    assert relation.inside < relation.samples
    assert "hard-press → manipulate" in str(report)


def test_verify_is_exact_where_samples_would_miss() -> None:
    """A goal 0.05 mN past the bound, and one unbounded towards it: both fail."""
    _, approach, hold, _, _ = grasp_funnels()
    entry = hold.domain.bounds["force"][0] + 2 * PROPOSED_MARGIN["force"]
    for low in (entry - 5e-5, -math.inf):
        goal = Box({"force": (low, 0.3), "speed": (0.0, 0.5)})
        sliver = Funnel("sliver", approach.domain, goal, approach.make)
        supervisor = FunnelSupervisor([sliver, hold], margin=PROPOSED_MARGIN)
        relation = supervisor.verify(50).relations[0]
        assert not relation.holds
        assert relation.tightest == "force"
        assert relation.slack == pytest.approx(low - entry, abs=1e-9)


def test_a_margin_wider_than_the_slack_breaks_the_relations() -> None:
    """The margin is part of the check. At 0.14 N of force margin for every funnel
    (the proposal's 0.03 N verifies):

    - the approach's goal (from 0.31 N) leaves the hold's entry (0.035 N plus
      twice the margin);
    - the hold's goal (0.17–0.33 N) leaves its own domain (from 0.035 N plus
      the margin) and the stabilization's entry (``force_error`` up to 0.5 N
      less twice the margin, with ``F_ref`` from 0.1 N);
    - the stabilization's goal (``F_ref`` ± 0.03 N, up to 0.63 N) leaves its own
      domain (up to 0.75 N less the margin).
    """
    assert FunnelSupervisor(margin=PROPOSED_MARGIN).verify(100).ok
    wide = {**PROPOSED_MARGIN, "force": 0.14, "force_error": 0.14}
    report = FunnelSupervisor(margin=wide).verify(100)
    assert [(r.kind, r.source, r.destination) for r in report.failing] == [
        ("prepares", "approach", "hold"),
        ("prepares", "hold", "stabilize"),
        ("keeps", "hold", "hold"),
        ("keeps", "stabilize", "stabilize"),
    ]


# -- the run-time rules ---------------------------------------------------------------
def test_the_running_funnel_contains_the_estimate_unless_none_does() -> None:
    supervisor = FunnelSupervisor()
    seen = {"contained": 0, "none": 0}

    def check(sup: FunnelSupervisor) -> None:
        k = sup.active_index
        if sup.contains(k, sup.estimate):
            seen["contained"] += 1
            return
        assert not any(
            sup.contains(j, sup.estimate) for j in range(len(sup.funnels))
        ), f"{sup.active} runs outside its domain while another contains {sup.estimate}"
        # documented: the nearest domain, the active one kept within the band
        nearest = sup.violation(sup.nearest(sup.estimate), sup.estimate)
        assert sup.violation(k, sup.estimate) <= nearest + 1.0 + sup.entry_band + 1e-12
        seen["none"] += 1

    env = _env()
    for seed in (0, 66):  # 66: the fingertip slides off; no domain holds for a while
        _run(supervisor, env, seed, check)
    assert seen["contained"] > 1000
    assert seen["none"] > 0  # the nearest-domain rule is exercised


def test_a_higher_funnel_must_hold_its_domain_for_the_dwell() -> None:
    """Feed estimates by hand: the approach → hold handover comes ``dwell`` after
    the first sample at which the hold's domain holds the estimate with the entry band."""
    for dwell in (0.004, 0.01):
        supervisor = FunnelSupervisor(dwell=dwell)
        obs = np.zeros(8, dtype=np.float32)
        model = supervisor.controllers.model
        obs[0:2] = model.static_equilibrium(1.2)  # past the preshape pose, free
        obs[3], obs[4] = 0.3, 0.006
        supervisor.predict(obs, episode_start=True)
        assert supervisor.active == "approach"
        obs[2] = 0.4  # touching, well inside the hold's domain
        first = None
        while supervisor.active == "approach":
            supervisor.predict(obs)
            if first is None and supervisor.contains(2, supervisor.estimate, 1.0):
                first = supervisor.time
            assert supervisor.time < 0.2
        assert supervisor.switches[-1].destination == "hold"
        assert supervisor.switches[-1].time - first == pytest.approx(dwell, abs=1e-9)


def test_hysteresis_keeps_noise_at_a_boundary_from_chattering() -> None:
    """A noisy force rising through a handover: one switch, and dozens without hysteresis.

    Two funnels that differ only in force (so the hand-fed, motionless
    observations cannot trip a speed bound): ``a`` holds below 0.5 N, ``b``
    from 0.06 N. The measured force ramps through the boundary with 30 mN of
    noise (three times the default sensor's).
    """
    _, approach, _, stabilize, _ = grasp_funnels()

    def switches(seed: int, **settings) -> int:
        a = Funnel(
            "a",
            Box({"force": (-math.inf, 0.5)}),
            Box({"force": (0.1, 0.4)}),
            approach.make,
        )
        b = Funnel(
            "b", Box({"force": (0.06, 3.0)}), Box({"force": (0.2, 0.4)}), stabilize.make
        )
        supervisor = FunnelSupervisor([a, b], margin=PROPOSED_MARGIN, **settings)
        obs = np.zeros(8, dtype=np.float32)
        obs[0:2] = supervisor.controllers.model.static_equilibrium(1.2)
        obs[3], obs[4] = 0.3, 0.006
        noise = np.random.default_rng(seed)
        for k in range(2000):
            obs[2] = 0.02 + 0.1 * k / 1000 + noise.normal(0.0, 0.03)
            supervisor.predict(obs, episode_start=k == 0)
        return [s.destination for s in supervisor.switches]

    for seed in range(3):
        assert switches(seed) == ["a", "b"]
        assert len(switches(seed, entry_band=0.0, dwell=0.0)) > 10


def test_switches_stay_few_under_ten_times_the_noise() -> None:
    """Ten times the noise (5 mrad, 0.1 N): tens of switches in 5 s, not thousands.

    The bound, 150 per episode, is above the most measured over 200 episodes
    (104, README: ``--noise-scale 10``; 20 on average); switching at every
    sample would be 5000.
    """
    env = _env(noise_scale=10.0)
    counts = []
    for seed in range(3):
        supervisor = FunnelSupervisor(sensors=default_sensors(10.0))
        _run(supervisor, env, seed)
        counts.append(len(supervisor.switches))
    assert max(counts) <= 150, counts


def test_an_episode_does_not_depend_on_the_one_before() -> None:
    """Seed 4 after seed 3 runs exactly as seed 4 on a fresh supervisor."""

    def actions(supervisor: FunnelSupervisor, seed: int) -> list[float]:
        record = []
        env = _env()
        obs, _ = env.reset(seed=seed)
        for k in range(1500):
            action, _ = supervisor.predict(obs, episode_start=k == 0)
            record.append(float(action[0]))
            obs, *_ = env.step(action)
        return record

    used = FunnelSupervisor()
    actions(used, 3)
    assert actions(used, 4) == actions(FunnelSupervisor(), 4)


def test_fixed_seeds_complete_the_full_task() -> None:
    """Seeds 0–5 in a row (the failing seeds of 200 are counted by the expensive
    regression test of the headline figures, not skipped here)."""
    supervisor = FunnelSupervisor()
    env = _env()
    for seed in range(6):
        info = _run(supervisor, env, seed)
        assert info["termination_reason"] == "success", (seed, supervisor.switch_log())
        names = [s.destination for s in supervisor.switches]
        # the chain in order (the hold may be skipped: the task confirms a light
        # touch the approach held), a fall back or two allowed (a slipping contact)
        assert names[:2] == ["preshape", "approach"], names
        chain = [f.name for f in supervisor.funnels]
        firsts = [chain.index(n) for n in dict.fromkeys(names)]
        assert firsts == sorted(firsts), names
        assert {"stabilize", "manipulate"} <= set(names), names
        assert names[-1] == "manipulate"
        assert len(names) <= 8, names
        assert all(math.isfinite(s.time) and s.reason for s in supervisor.switches)


def test_a_user_funnel_joins_the_chain() -> None:
    """Any object with the interface composes; the supervisor runs it."""
    preshape, approach, hold, stabilize, manipulate = grasp_funnels()

    class Finish:  # the manipulation's controller, held once the object is near s*
        name = "finish"
        domain = Box(
            {
                # near s*: the travel's measured margin while manipulating is
                # millimetres (the contact's penetration changes with the force)
                "travel_error": (-0.02, 0.02),
                "force": (0.05, 2.9),
                "manipulating": (1.0, 1.0),
            }
        )
        goal = manipulate.goal
        # the manipulation's controller: its measured margins (a proposal's box)
        evidence = {"status": "proposal", "margin": manipulate.evidence["margin"]}

        def controller(self, obs, estimator):
            return manipulate.controller(obs, estimator)

    chain = [preshape, approach, hold, stabilize, manipulate, Finish()]
    supervisor = FunnelSupervisor(chain)
    assert supervisor.verify(100).relations[-1].destination == "finish"
    assert supervisor.margin["finish"] == manipulate.evidence["margin"]
    _run(supervisor, _env(), seed=0)
    assert "finish" in [s.destination for s in supervisor.switches]
    # a funnel without margins is checked with the widest measured ones
    bare = Funnel("bare", Finish.domain, Finish.goal, manipulate.make)
    widest = {
        name: max(f.evidence["margin"][name] for f in chain[:-1])
        for name in chain[0].evidence["margin"]
    }
    margins = FunnelSupervisor([*chain[:-1], bare]).margin["bare"]
    assert margins == {k: v for k, v in widest.items() if v}


def test_bad_arguments_name_themselves() -> None:
    with pytest.raises(ValueError, match="funnels"):
        FunnelSupervisor([])
    with pytest.raises(TypeError, match=r"funnels\[0\]"):
        FunnelSupervisor([object()])
    with pytest.raises(ValueError, match="unique"):
        FunnelSupervisor(grasp_funnels()[:1] * 2)
    with pytest.raises(ValueError, match="dwell"):
        FunnelSupervisor(dwell=-1.0)
    with pytest.raises(ValueError, match=r"margin\['force'\].*\[N\]"):
        FunnelSupervisor(margin={"force": -0.1})
    with pytest.raises(ValueError, match="name must be one of the funnels"):
        FunnelSupervisor().build("bogus", np.zeros(8))
    with pytest.raises(TypeError, match="domain must be a Box"):
        Funnel("x", {"force": (0, 1)}, Box(), grasp_funnels()[0].make)
    with pytest.raises(ValueError, match="margin must be given"):
        FunnelSupervisor([Funnel("x", Box(), Box(), grasp_funnels()[0].make)])
    with pytest.raises(ValueError, match="unknown feature 'forse'"):
        Box({"forse": (0.0, 1.0)})
    with pytest.raises(ValueError, match=r"bounds\['force'\].*\[N\]"):
        Box({"force": (1.0, 0.0)})


# -- the boxes ---------------------------------------------------------------------
def test_a_margin_shrinks_a_box_but_not_at_a_floor(rng) -> None:
    box = Box({"force": (0.1, 0.5), "speed": (0.0, 1.0)})
    point = np.zeros(len(FEATURES))
    point[FEATURES.index("force")] = 0.12
    point[FEATURES.index("speed")] = 0.0  # at rest: the speed's floor is no boundary
    assert box.contains(point)
    assert box.contains(point, {"speed": 0.3})
    assert not box.contains(point, {"force": 0.03})
    samples = box.sample(300, rng)
    assert samples.shape == (300, len(FEATURES))
    assert box.contains(samples).all()
    assert samples[:, FEATURES.index("force")].min() >= 0.1


def test_the_touch_point_is_where_the_contact_began() -> None:
    """Noise over the threshold before the touch does not anchor it; a later contact
    does not move it."""
    estimator = GraspEstimator()
    model = estimator.model
    obs = np.zeros(8)
    obs[3], obs[4] = 0.3, 0.006
    poses = [model.static_equilibrium(1.0 + 0.001 * k) for k in range(300)]
    for k, q in enumerate(poses):
        obs[0:2] = q
        # a noise spike that takes the filtered force over 0.05 N, then the touch
        obs[2] = 2.0 if k == 20 else (0.5 if k >= 200 else 0.0)
        estimator.update(k * 1e-3, obs, None)
        if k == 20:
            assert estimator.force > estimator.touch_force
    estimator.confirm_touch()
    # the touch's first sample: the 10 ms filter has the force at 0.048 N there
    np.testing.assert_allclose(
        estimator.touch_point, model.fingertip_position(poses[200])
    )
    before = estimator.touch_point.copy()
    estimator.confirm_touch()
    np.testing.assert_array_equal(estimator.touch_point, before)
    with pytest.raises(ValueError, match="slide_direction"):
        GraspEstimator(slide_direction=(0.0, 0.0))
    with pytest.raises(ValueError, match="history"):
        GraspEstimator(history=0)


def test_each_relation_says_whether_it_rests_on_proof_or_on_samples():
    from funnelgrasp.funnels.evidence import certificate_evidence
    from funnelgrasp.funnels.funnel import evidence_kind

    chain = grasp_funnels()
    report = FunnelSupervisor(chain).verify(100)
    # the grasp's funnels carry Monte-Carlo measurements: samples, however exact
    # the inclusions
    assert {r.source_evidence for r in report.relations} == {"montecarlo"}
    assert {r.rests_on for r in report.relations} == {"samples"}
    assert "rests on samples (montecarlo, montecarlo)" in str(report.relations[0])
    assert report.as_dict()["relations"][0]["rests_on"] == "samples"
    # a chain whose funnels both carry certificates rests on proof; one
    # proposal makes its relations rest on nothing measured
    record = {
        "kind": "certificate",
        "holds": True,
        "rho": 1.0,
        "P": [[1.0]],
        "ball_radius": 1.0,
        "degree": {"sos": 4},
        "solver": "csdp",
        "tolerances": {"backoff": 0.98},
        "corners": [{"check": {"holds": True}}],
        "covers": "a test",
        "loop": {},
    }
    # (the bookkeeping only: no funnel here runs a certified loop)
    for funnel in chain[1:3]:
        funnel.evidence = {
            **certificate_evidence(record, "a test", "the bookkeeping's test"),
            "margin": funnel.evidence["margin"],
        }
    report = FunnelSupervisor(chain).verify(100)
    kinds = {(r.source, r.destination): r.rests_on for r in report.relations}
    assert kinds["approach", "hold"] == "proof"
    assert kinds["preshape", "approach"] == "samples"
    chain[0].evidence = {"status": "proposal", "margin": chain[0].evidence["margin"]}
    report = FunnelSupervisor(chain).verify(100)
    assert report.relations[0].rests_on == "proposal"
    with pytest.raises(ValueError, match="evidence kind must be one of"):
        evidence_kind({"kind": "hunch"})
    with pytest.raises(ValueError, match="holds True"):
        certificate_evidence({**record, "holds": False}, "a test", "a claim")
    with pytest.raises(ValueError, match="claim must say why"):
        certificate_evidence(record, "a test", " ")
    # records stored before kinds were: a measurement is Monte Carlo
    assert evidence_kind({"status": "measured"}) == "montecarlo"
    assert evidence_kind({"kind": "sampled", "rho": 1.0}) == "sampled"
    assert evidence_kind(None) == "proposal"
