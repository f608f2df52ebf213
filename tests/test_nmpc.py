"""The NMPC flies what it planned (issue 10): ideal-world regression, the link latency in the
plant, replans' predictions against the flight, and ring events replanning at once."""

import pytest

from vpm_taichi import flight, perching, scenarios
from vpm_taichi.missions import load_mission, parse_mission

#: Small but not degenerate: the offline plan still converges to a perch a few cm off.
SMALL = {
    "planner": {"samples": 64, "offline_iterations": 15},
    "policy": {"samples": 48},
    "controller": {"replan_samples": 48, "replan_fit_samples": 48, "replan_iterations": 2},
}

pytestmark = pytest.mark.f32  # the flights as `vpm fly` flies them


def _mission(base="perch.yaml", sitl=None, **sections):
    data = load_mission(base).model_dump()
    for section, values in {**SMALL, **sections}.items():
        data[section].update(values)
    if sitl is not None:  # `ideal` fills what is not given, the controller's latencies too
        data["sitl"] = sitl
        for k in ("link_latency_s", "mocap_latency_s"):
            data["controller"].pop(k)
    return parse_mission(data)


def _fly(m, condition="undisturbed", seed=0):
    sim = scenarios.simulator_for(m)
    plan = flight.offline_plan(m, perching.PerchPlanner(sim, m.perch_settings()))
    return flight.fly(m, condition=condition, seed=seed, fast=True, plan=plan, record_wake=False)


def test_ideal_switch_turns_every_imperfection_off_unless_set():
    m = _mission(sitl={"ideal": True, "link_latency_s": 0.03})
    s = m.sitl
    assert s.truth_dt == m.simulation.dt and s.launch_std == (0.0,) * 7
    assert s.mocap_noise_m == s.mocap_latency_s == s.operator_jitter_s == 0.0
    assert s.link_latency_s == 0.03 and m.controller.link_latency_s == 0.03
    assert m.controller.mocap_latency_s == 0.0
    assert parse_mission(m.model_dump()) == m  # resolved: a dumped mission re-parses the same


@pytest.mark.parametrize(
    "sitl, limit",
    [({"ideal": True}, 0.05), ({"ideal": True, "link_latency_s": 0.03}, 0.10)],
    ids=["ideal", "link-latency"],
)
def test_undisturbed_perch_in_the_ideal_world(sitl, limit):
    """Issue 10's requirement: the ideal world perches, and the 30 ms link latency, part of
    the plant the planner and the TVLQR reason about, costs a few cm, not the 59 cm it cost
    before. With this test's small budget one flight is a draw of the planner's samples (a
    last-bit change in the kernel's summation order once moved seed 0's link-latency flight
    from 10.8 to 12.9 cm), so the median of five is asserted: measured 3.4 cm ideal (2.1 to
    4.5 over planner seeds 0-4) and 6.8 cm with the latency (3.9 to 7.5); 1.8 and 6.0 cm
    with symplectic Euler in x and z; 8.1 and 10.7 cm while the ideal world's truth still
    acted each frame up to a truth step late."""
    errors = []
    for seed in range(5):
        log = _fly(_mission(sitl=sitl, planner={**SMALL["planner"], "seed": seed}))
        assert log.aborted is None
        assert not any(r.late for r in log.replans)
        errors.append(log.final_error)
    assert sorted(errors)[2] < limit, errors


def test_replans_predict_the_flown_final_error():
    """Undisturbed, each accepted replan's nominal (a rolled-out trajectory, delay included)
    ends where the flight ends, within 5 cm; J and the prediction are logged."""
    log = _fly(_mission(sitl={"ideal": True, "link_latency_s": 0.03}))
    acc = [r for r in log.replans if r.accepted]
    assert len(acc) >= 3
    for r in acc:
        assert r.cost is not None and r.cost >= 0
        assert abs(r.predicted_error - log.final_error) < 0.05, (r.id, r.predicted_error)


@pytest.mark.parametrize("fired", [0.05, -0.15])  # in flight; on the launcher (the mission's)
def test_ring_trigger_replans_within_one_control_period_and_supersedes(fired):
    m = _mission("perch_disturbed.yaml", disturbance={"inject_time": fired})
    log = _fly(m, "compensated", seed=3)
    assert log.aborted is None and log.trigger_t is not None
    assert (log.trigger_t < 0) == (fired < 0)
    heard = max(log.trigger_t, 0.0)  # heard on the launcher: it enters the model at launch
    first = min(r.t_request for r in log.replans if r.t_request >= heard)
    assert first - heard <= 1.0 / m.controller.rate_hz + 1e-9
    ring = [r for r in log.replans if r.event == "ring"]
    assert len(ring) == 1 and ring[0].t_request == first
    # a reply planned without the ring never takes over once the ring is in the model
    before = [r for r in log.replans if r.id < ring[0].id and r.t_reply is not None]
    assert not any(r.accepted and r.t_reply >= first for r in before)
    assert any(r.accepted for r in log.replans if r.id >= ring[0].id)


def test_each_replan_is_built_on_the_policy_that_takes_effect_on_its_tick(monkeypatch):
    """At 10 Hz with a 100 ms planning latency, reply n − 1 takes effect on the tick that
    requests n: the request projects with it and warm-starts from its mean. The request
    was built before that tick's reply was taken in, on reply n − 2 (two interleaved MPPI
    chains, each advancing every 0.2 s)."""
    from vpm_taichi.controller import NMPC

    built_on = {}
    request = NMPC.request

    def recording(self, t, x_hat, req_id, event=None):
        built_on[req_id] = self.policy.id
        return request(self, t, x_hat, req_id, event)

    monkeypatch.setattr(NMPC, "request", recording)
    log = _fly(_mission())
    accepted = {r.id for r in log.replans if r.accepted}
    assert len(built_on) >= 5 and {1, 2, 3} <= accepted
    assert all(built_on[n] == n - 1 for n in built_on if n >= 2 and n - 1 in accepted), built_on
