# Benchmark task carshare_env/Grid-Incidents-v0: a 10x10 two-way grid, 8 CAVs on repeated
# tasks between random intersections, RSUs on the four corners only, probe sensing
# (cav_radius_m: 0), and 8-12 standing queues drawn per episode where the fleet drives.
# With a sensing radius that reaches the next intersection (30 m or more) a CAV sees every
# exit before it chooses, re-routes locally at almost no cost on a grid, and the headroom
# vanishes (about 1 % on train seeds); so the task uses probe sensing. Designed on train
# seeds 1000+ only (docs/benchmark.md).
name: grid_incidents
horizon_s: 900             # [s] 15 min
network:
  source: grid
  grid: {rows: 10, cols: 10, block_m: 100.0, lanes: 1, speed_mps: 13.9, two_way: true}
traffic:
  n_vehicles: 200
  warmup_s: 60             # [s]
  phases:
    - {name: normal, start_s: 0}
    - {name: disrupted, start_s: 120}
sensing:
  cav_radius_m: 0          # [m] a CAV reports its own edge only
  rsus:
    - {node: 0, range_m: 60}
    - {node: 9, range_m: 60}
    - {node: 90, range_m: 60}
    - {node: 99, range_m: 60}
fleet:
  n_cavs: 8
demand:
  mode: repeated
disruptions:
  incidents:
    count: [8, 12]
    edges: [1, 3]
    both_directions: 0.5
    placement: demand
    phase: disrupted
    duration_s: [120, 300]   # [s]
    jam_fraction: [0.8, 0.95]
  surges: {phase: null}       # none drawn (count 0)
  rsu_outages: {phase: null}  # none drawn (count 0)
routing:
  beta: 0.0               # [1/s] tuned: evaluate.py --tune (train seeds), see task.tuned_beta
  informed:                # informed_aoi_shortest_path: tuned on train seeds 1000-1099
    prior_scale: 1.0       # (scripts/tune_reference.py; docs/results/benchmark/reference_tuning)
    structure_scale: 1.0
    memory_scale: 1.0
    delay_scale: 1.0
task:
  id: carshare_env/Grid-Incidents-v0
  version: 0
  tuned_beta: 0.0
  test_episodes: 50
  description: 10x10 two-way grid, 8 CAVs, corner RSUs, probe sensing, 8-12 drawn standing queues
