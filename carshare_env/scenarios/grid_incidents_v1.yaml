# Benchmark task carshare_env/Grid-Incidents-v1 (suite carshare-v1): Grid-Incidents-v0
# (scenario grid_incidents): the same map, traffic,
# sensing, disruptions, seed ranges and tuned beta, but the policy routes every CAV, empty
# or loaded (env.transport_control: policy), and the observation adds what a
# partial-information policy needs (observation.features: route_risk, see
# carshare_env/envs/route_risk.py). The v0 task stays as it was. See docs/benchmark.md
# "Tasks v1".
extends: grid_incidents
name: grid_incidents_v1
env:
  transport_control: policy   # loaded CAVs decide too (the no-op: the fastest route, beta = 0)
observation:
  features: route_risk
task:
  id: carshare_env/Grid-Incidents-v1
  version: 1
  test_episodes: 100
  description: "v1 (every CAV routed, route-risk observation) of Grid-Incidents-v0: 10x10 two-way grid, 8 CAVs, corner RSUs, probe sensing, 8-12 drawn standing queues"
