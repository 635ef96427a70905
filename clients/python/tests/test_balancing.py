"""Client-side balancing over replicas, as docs/deployment.md tells Python clients to use the
headless Service: `dns:///…` with `round_robin`. The headless Service's DNS name resolves to
every ready pod's address; here a static `ipv4:` list of two real servers on 127.0.0.1 stands
in for it (the same resolver result to the channel), and each server's /metrics says how many
calls it answered.

Retries are off (`max_attempts=1`): a call that a replica's drain cost would fail the test."""

from __future__ import annotations

from clamp_planner import PlannerClient
from teams import table_one_team

# The channel's authority is by default its target; a list of addresses is no valid
# `:authority` (the server's HTTP/2 stack resets such streams with PROTOCOL_ERROR), so name
# the service, as the headless Service's DNS name does.
BALANCED = [("grpc.lb_policy_name", "round_robin"), ("grpc.default_authority", "clamp-planner:50051")]


def _balanced_client(*targets: str) -> PlannerClient:
    addresses = ",".join(targets)
    return PlannerClient(f"ipv4:{addresses}", timeout=10.0, max_attempts=1, options=BALANCED)


def test_round_robin_spreads_the_calls_over_every_replica(start_server):
    replicas = [start_server(metrics=True) for _ in range(2)]
    team = table_one_team()
    calls = 40
    with _balanced_client(*(r.target for r in replicas)) as client:
        client.wait_until_serving()
        for _ in range(calls):
            client.plan_followers(team)
    served = [r.requests_total("PlanFollowers") for r in replicas]
    assert sum(served) == calls, served
    # round_robin alternates over the READY subchannels; the first calls may all go to the
    # replica that connected first.
    assert min(served) >= calls // 4, served


def test_a_draining_replica_loses_no_call_of_a_balanced_client(start_server):
    # A rolling update or a scale-in: SIGTERM to one replica while a client keeps calling.
    # The draining server sends GOAWAY and closes its listener; the channel stops picking
    # it and the calls go to the other replica, none failing.
    leaving, staying = start_server(metrics=True), start_server(metrics=True)
    team = table_one_team()
    before, after = 40, 200
    with _balanced_client(leaving.target, staying.target) as client:
        client.wait_until_serving()
        for _ in range(before):
            client.plan_followers(team)
        assert leaving.requests_total("PlanFollowers") > 0
        leaving.process.terminate()
        for _ in range(after):
            client.plan_followers(team)
        assert leaving.process.wait(timeout=20) == 0, leaving.log()
        # Once the leaving replica has exited, every call is the staying one's.
        last = 20
        answered = staying.requests_total("PlanFollowers")
        for _ in range(last):
            client.plan_followers(team)
    assert staying.requests_total("PlanFollowers") == answered + last
    assert answered >= after // 2
