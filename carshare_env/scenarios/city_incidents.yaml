# Benchmark task carshare_env/City-Incidents-v0: a random planar city (300 intersections
# in 3.4 km x 3.4 km, streets about 190 m), 20 CAVs on repeated tasks between random
# intersections, 800 background vehicles, four sparse RSUs (150 m range, about 3 % of the
# streets), probe sensing (cav_radius_m: 0), and 24-36 standing queues drawn per episode
# where the fleet drives. Designed on train seeds 1000+ only (docs/benchmark.md).
name: city_incidents
horizon_s: 900             # [s] 15 min
network:
  source: planar
  planar: {n_nodes: 300, area_m: 3400.0, max_degree: 4, lanes: 1, speed_mps: 13.9, map_seed: 1}
traffic:
  n_vehicles: 800
  warmup_s: 60             # [s]
  phases:
    - {name: normal, start_s: 0}
    - {name: disrupted, start_s: 120}
sensing:
  cav_radius_m: 0          # [m] a CAV reports its own edge only
  rsus:
    - {name: sw, x_m: 850, y_m: 850, range_m: 150}
    - {name: se, x_m: 2550, y_m: 850, range_m: 150}
    - {name: nw, x_m: 850, y_m: 2550, range_m: 150}
    - {name: ne, x_m: 2550, y_m: 2550, range_m: 150}
fleet:
  n_cavs: 20
demand:
  mode: repeated
disruptions:
  incidents:
    count: [24, 36]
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
  id: carshare_env/City-Incidents-v0
  version: 0
  tuned_beta: 0.0
  test_episodes: 50
  description: random planar city (300 nodes, map seed 1), 20 CAVs, 4 RSUs, probe sensing, 24-36 drawn queues
