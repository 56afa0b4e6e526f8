name: campus_incidents_v1
horizon_s: 1500.0
network:
  source: campus
  grid:
    rows: 5
    cols: 5
    block_m: 100.0
    lanes: 1
    speed_mps: 13.9
    two_way: true
  planar:
    n_nodes: 60
    area_m: 1500.0
    max_degree: 4
    lanes: 1
    speed_mps: 13.9
    map_seed: 0
  graphml_path: null
  k_max_vpm: 0.15
  default_lanes: 1
  default_speed_mps: 13.9
  disconnected: largest_scc
traffic:
  backend: meso
  micro:
    step_s: 0.2
    lane_changes: true
  dt_s: 1.0
  v_min_mps: 0.5
  n_vehicles: 60
  volume: []
  incidents: []
  phases:
  - name: normal
    start_s: 0.0
  - name: disrupted
    start_s: 120.0
  turn_weights:
    straight: 1.0
    left: 1.0
    right: 1.0
  max_wait_s: 60.0
  warmup_s: 120.0
sensing:
  rsus:
  - name: west_gate
    node: W12
    x_m: null
    y_m: null
    range_m: 60.0
    edges: null
  cav_radius_m: 0.0
  miss_prob: 0.0
  delay_s: 0.0
  aoi_edges: all
  full_information: false
fleet:
  n_cavs: 3
  start_nodes: null
  dwell_s: 10.0
demand:
  mode: repeated
  pickup_nodes:
  - W00
  - W01
  - W10
  - W11
  - W20
  - W21
  pickup_weights: null
  dropoff_nodes:
  - E01
  - E02
  - E11
  - E12
  - E21
  - E22
  dropoff_weights: null
  trips: []
  rate_per_min: 1.0
  zones: []
  rate_profile: {}
  max_wait_s: 300.0
  dispatcher: greedy_nearest
  dispatch_interval_s: 10.0
  allow_reassign: false
  idle_policy: stay
  idle_decision_interval_s: 30.0
routing:
  beta: 0.02
  informed:
    prior_scale: 1.0
    memory_scale: 1.0
    structure_scale: 1.0
    delay_scale: 1.0
    jam_threshold: 0.5
    loaded: informed
env:
  max_slots: 6
  max_step_s: 60.0
  invalid_action: noop
  transport_control: policy
  stale_threshold_s: 60.0
  time_scale_s: 60.0
  render_color: aoi
  infos: flat
  action_mask: obs
  rewards:
    delivery: 1.0
    pickup: 0.2
    time_cost: 0.001
    info_gain: 0.0005
    team_aoi: 0.0
    team_delivery: 0.0
observation:
  mode: vector
  features: route_risk
simulator:
  kernels: auto
evaluation:
  policy_map: {}
  travel_time_cavs: null
  paper_reference: false
disruptions:
  incidents:
    phase: disrupted
    start_s: null
    duration_s:
    - 120.0
    - 300.0
    count:
    - 8
    - 12
    edges:
    - 1
    - 3
    both_directions: 0.5
    uncovered_only: false
    jam_fraction:
    - 0.8
    - 0.95
    speed_factor:
    - 1.0
    - 1.0
    capacity_factor:
    - 1.0
    - 1.0
    placement: demand
  surges:
    phase: null
    start_s: null
    duration_s:
    - 120.0
    - 300.0
    count:
    - 0
    - 0
    vehicles:
    - 20
    - 40
    radius_m:
    - 150.0
    - 250.0
    respawn_s: 60.0
    placement: demand
  rsu_outages:
    phase: null
    start_s: null
    duration_s:
    - 120.0
    - 300.0
    count:
    - 0
    - 0
task:
  id: carshare_env/Campus-Incidents-v1
  version: 1
  seeds:
    train:
      start: 1000
      stop: 2147483648
    validation:
      start: 500
      stop: 600
    test:
      start: 0
      stop: 100
  tuned_beta: 0.02
  test_episodes: 100
  held_out: false
  description: 'v1 (every CAV routed, route-risk observation) of Campus-Incidents-v0:
    the paper''s campus, 3 CAVs, 60 background vehicles, probe sensing, 8-12 drawn
    standing queues per episode'
