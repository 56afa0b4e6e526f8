# Benchmark task carshare_env/City-Incidents-HeldOut-v1 (suite carshare-v1): City-Incidents-HeldOut-v0
# (scenario city_incidents_heldout): the same map, traffic,
# sensing, disruptions, seed ranges and tuned beta, but the policy routes every CAV, empty
# or loaded (env.transport_control: policy), and the observation adds what a
# partial-information policy needs (observation.features: route_risk, see
# carshare_env/envs/route_risk.py). The v0 task stays as it was. See docs/benchmark.md
# "Tasks v1".
extends: city_incidents_heldout
name: city_incidents_heldout_v1
env:
  transport_control: policy   # loaded CAVs decide too (the no-op: the fastest route, beta = 0)
observation:
  features: route_risk
task:
  id: carshare_env/City-Incidents-HeldOut-v1
  version: 1
  test_episodes: 100
  description: "v1 (every CAV routed, route-risk observation) of City-Incidents-HeldOut-v0: held-out map: City-Incidents-v0 with map seed 2 (20 CAVs, 4 RSUs, probe sensing, 24-36 drawn queues)"
