# Benchmark task carshare_env/Campus-OnDemand-Incidents-v0: on-demand car-sharing on the
# campus. Requests arrive at 1.0/min west -> east (more than 3 CAVs can serve, so every
# minute a CAV saves is a request served), a request not picked up within 300 s is dropped,
# and the optimal dispatcher matches them on the twin's travel times. Idle CAVs are agents
# too: they decide at every node and every 30 s while waiting (the no-op waits), so
# exploration competes with readiness. Probe sensing (cav_radius_m: 0), no RSU, 6-10
# standing queues drawn per episode. Designed on train seeds 1000+ only (with the west-gate
# RSU the headroom on train seeds was +11.2 % [8.6, 13.9], without it +16.1 % [12.8, 20.1]).
name: campus_on_demand_incidents
horizon_s: 1500            # [s] 25 min
network:
  source: campus
traffic:
  dt_s: 1.0                # [s]
  n_vehicles: 40
  warmup_s: 120            # [s]
  phases:
    - {name: normal, start_s: 0}
    - {name: disrupted, start_s: 120}
sensing:
  cav_radius_m: 0          # [m] a CAV reports its own edge only
  rsus: []                 # no RSU: the twin knows only what the CAVs drive
fleet:
  n_cavs: 3
  dwell_s: 10              # [s]
demand:
  mode: on_demand
  pickup_nodes: [W00, W01, W10, W11, W20, W21]
  dropoff_nodes: [E01, E02, E11, E12, E21, E22]
  rate_per_min: 1.0        # [1/min]
  max_wait_s: 300          # [s]
  dispatcher: optimal
  dispatch_interval_s: 10  # [s]
  idle_policy: stay
  idle_decision_interval_s: 30  # [s]
disruptions:
  incidents:
    count: [6, 10]
    edges: [1, 3]
    both_directions: 0.5
    placement: demand
    phase: disrupted
    duration_s: [120, 300]   # [s]
    jam_fraction: [0.8, 0.95]
  surges: {phase: null}       # none drawn (count 0)
  rsu_outages: {phase: null}  # none drawn (count 0)
routing:
  beta: 0.05               # [1/s] tuned: evaluate.py --tune (train seeds), see task.tuned_beta
  informed:                # informed_aoi_shortest_path: tuned on train seeds 1000-1199
    prior_scale: 0.5       # (scripts/tune_reference.py; docs/results/benchmark/reference_tuning)
    structure_scale: 1.0
    memory_scale: 1.0
    delay_scale: 1.0
task:
  id: carshare_env/Campus-OnDemand-Incidents-v0
  version: 0
  tuned_beta: 0.05
  test_episodes: 50
  description: on-demand requests (1.0/min, 300 s wait limit) on the campus, no RSU, idle CAVs are agents, 6-10 drawn queues
