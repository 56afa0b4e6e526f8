# Benchmark task carshare_env/Campus-Incidents-v0: the paper's campus (3 CAVs, repeated
# tasks west -> east) with incidents drawn afresh per episode instead of one hand-placed jam.
# Why there is headroom: CAVs report only the road they drive (probe sensing,
# cav_radius_m: 0) and one RSU watches the west gate, so the twin learns of a queue only when
# a CAV is in it; 8-12 standing queues (80-95 % of capacity, what the twin sees) per episode
# sit where the fleet drives (demand placement). A twin that saw every edge every tick
# delivers > 8 % more (docs/benchmark.md). Designed on train seeds 1000+ only.
name: campus_incidents
horizon_s: 1500            # [s] 25 min
network:
  source: campus
traffic:
  dt_s: 1.0                # [s]
  n_vehicles: 60           # background vehicles
  warmup_s: 120            # [s]
  phases:
    - {name: normal, start_s: 0}        # no disruption yet
    - {name: disrupted, start_s: 120}   # incidents are drawn in this window
sensing:
  cav_radius_m: 0          # [m] a CAV reports its own edge only
  rsus:
    - {name: west_gate, node: W12, range_m: 60}
fleet:
  n_cavs: 3
  dwell_s: 10              # [s]
demand:
  mode: repeated
  pickup_nodes: [W00, W01, W10, W11, W20, W21]
  dropoff_nodes: [E01, E02, E11, E12, E21, E22]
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
  beta: 0.02               # [1/s] tuned: evaluate.py --tune (train seeds), see task.tuned_beta
  informed:                # informed_aoi_shortest_path: tuned on train seeds 1000-1199
    prior_scale: 0.5       # (scripts/tune_reference.py; docs/results/benchmark/reference_tuning)
    structure_scale: 1.0
    memory_scale: 1.0
    delay_scale: 1.0
task:
  id: carshare_env/Campus-Incidents-v0
  version: 0
  tuned_beta: 0.02
  test_episodes: 50
  description: the paper's campus, 3 CAVs, 60 background vehicles, probe sensing, 8-12 drawn standing queues per episode
