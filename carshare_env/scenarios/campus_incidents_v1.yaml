# Benchmark task carshare_env/Campus-Incidents-v1 (suite carshare-v1): Campus-Incidents-v0
# (scenario campus_incidents): the same map, traffic,
# sensing, disruptions, seed ranges and tuned beta, but the policy routes every CAV, empty
# or loaded (env.transport_control: policy), and the observation adds what a
# partial-information policy needs (observation.features: route_risk, see
# carshare_env/envs/route_risk.py). The v0 task stays as it was. See docs/benchmark.md
# "Tasks v1".
extends: campus_incidents
name: campus_incidents_v1
env:
  transport_control: policy   # loaded CAVs decide too (the no-op: the fastest route, beta = 0)
observation:
  features: route_risk
task:
  id: carshare_env/Campus-Incidents-v1
  version: 1
  test_episodes: 100
  description: "v1 (every CAV routed, route-risk observation) of Campus-Incidents-v0: the paper's campus, 3 CAVs, 60 background vehicles, probe sensing, 8-12 drawn standing queues per episode"
