# Benchmark task carshare_env/LargeCity-Incidents-v0, for scale: city_large's 100x100
# two-way grid (10,000 intersections, 39,600 edges), 200 CAVs on repeated tasks among 50
# hubs, 10,000 background vehicles, five RSUs, probe sensing (cav_radius_m: 0), and 48-64
# standing queues (stretches of 2-5 edges) drawn per episode where the fleet drives. An
# episode costs 40-80 s per policy on 2 shared cores, so the task runs 10 minutes and
# reports 10 test seeds. Designed on train seeds 1000+ only (README, "The benchmark").
# Not shipped as package data nor registered, and not in the suite carshare-v0 (run it by
# path: evaluate.py --scenario configs/benchmark/large_city_incidents.yaml): at 1-2 min per
# policy-episode on the shared machine it is too big for the every-shipped-scenario tests.
# beta tuned on 20 train seeds over {0, 0.02} only; the test run covers the two policies
# of the criterion (README, "The benchmark").
name: large_city_incidents
horizon_s: 600             # [s] 10 min
network:
  source: grid
  grid: {rows: 100, cols: 100, block_m: 100.0, lanes: 1, speed_mps: 13.9, two_way: true}
traffic:
  n_vehicles: 10000
  warmup_s: 0
  phases:
    - {name: normal, start_s: 0}
    - {name: disrupted, start_s: 60}
sensing:
  cav_radius_m: 0          # [m] a CAV reports its own edge only
  rsus:
    - {node: 0, range_m: 100}
    - {node: 99, range_m: 100}
    - {node: 9900, range_m: 100}
    - {node: 9999, range_m: 100}
    - {node: 5050, range_m: 100}
fleet:
  n_cavs: 200
demand:
  mode: repeated
  pickup_nodes: [202, 1010, 1818, 2626, 3434, 4242, 5050, 5858, 6666, 7474, 8282, 9090, 9797,
                 2020, 4040, 6060, 8080, 2080, 8020, 4060, 6040, 1090, 9010, 3070, 7030]
  dropoff_nodes: [505, 1515, 2525, 3535, 4545, 5555, 6565, 7575, 8585, 9595, 1585, 8515,
                  3050, 5030, 7050, 5070, 2550, 7550, 5025, 5075, 1050, 9050, 5010, 5090, 4949]
disruptions:
  incidents:
    count: [48, 64]
    edges: [2, 5]
    both_directions: 0.5
    placement: demand
    phase: disrupted
    duration_s: [120, 300]   # [s]
    jam_fraction: [0.8, 0.95]
  surges: {phase: null}       # none drawn (count 0)
  rsu_outages: {phase: null}  # none drawn (count 0)
routing:
  beta: 0.02               # [1/s] tuned: --tune routing.beta=0,0.02 on train seeds 1000-1019 (20.90 vs 21.00)
task:
  id: carshare_env/LargeCity-Incidents-v0
  version: 0
  tuned_beta: 0.02
  test_episodes: 10
  description: "candidate, not in carshare-v0: the 100x100 grid of city_large grid, 200 CAVs, 5 RSUs, probe sensing, 48-64 drawn queues"
