name: large_city_incidents
horizon_s: 600.0
network:
  source: grid
  grid:
    rows: 100
    cols: 100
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
  n_vehicles: 10000
  volume: []
  incidents: []
  phases:
  - name: normal
    start_s: 0.0
  - name: disrupted
    start_s: 60.0
  turn_weights:
    straight: 1.0
    left: 1.0
    right: 1.0
  max_wait_s: 60.0
  warmup_s: 0.0
sensing:
  rsus:
  - name: rsu
    node: 0
    x_m: null
    y_m: null
    range_m: 100.0
    edges: null
  - name: rsu
    node: 99
    x_m: null
    y_m: null
    range_m: 100.0
    edges: null
  - name: rsu
    node: 9900
    x_m: null
    y_m: null
    range_m: 100.0
    edges: null
  - name: rsu
    node: 9999
    x_m: null
    y_m: null
    range_m: 100.0
    edges: null
  - name: rsu
    node: 5050
    x_m: null
    y_m: null
    range_m: 100.0
    edges: null
  cav_radius_m: 0.0
  miss_prob: 0.0
  delay_s: 0.0
  aoi_edges: all
  full_information: false
fleet:
  n_cavs: 200
  start_nodes: null
  dwell_s: 10.0
demand:
  mode: repeated
  pickup_nodes:
  - 202
  - 1010
  - 1818
  - 2626
  - 3434
  - 4242
  - 5050
  - 5858
  - 6666
  - 7474
  - 8282
  - 9090
  - 9797
  - 2020
  - 4040
  - 6060
  - 8080
  - 2080
  - 8020
  - 4060
  - 6040
  - 1090
  - 9010
  - 3070
  - 7030
  pickup_weights: null
  dropoff_nodes:
  - 505
  - 1515
  - 2525
  - 3535
  - 4545
  - 5555
  - 6565
  - 7575
  - 8585
  - 9595
  - 1585
  - 8515
  - 3050
  - 5030
  - 7050
  - 5070
  - 2550
  - 7550
  - 5025
  - 5075
  - 1050
  - 9050
  - 5010
  - 5090
  - 4949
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
env:
  max_slots: 6
  max_step_s: 60.0
  invalid_action: noop
  transport_control: autopilot
  stale_threshold_s: 60.0
  time_scale_s: 60.0
  render_color: aoi
  rewards:
    delivery: 1.0
    pickup: 0.2
    time_cost: 0.001
    info_gain: 0.0005
    team_aoi: 0.0
observation:
  mode: vector
evaluation:
  policy_map: {}
  travel_time_cavs: null
disruptions:
  incidents:
    count:
    - 48
    - 64
    edges:
    - 2
    - 5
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
    phase: disrupted
    start_s: null
    duration_s:
    - 120.0
    - 300.0
    placement: demand
  surges:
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
    phase: null
    start_s: null
    duration_s:
    - 120.0
    - 300.0
    placement: demand
  rsu_outages:
    count:
    - 0
    - 0
    phase: null
    start_s: null
    duration_s:
    - 120.0
    - 300.0
task:
  id: carshare_env/LargeCity-Incidents-v0
  version: 0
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
  test_episodes: 10
  held_out: false
  description: 'candidate, not in carshare-v0: the 100x100 grid of city_large grid,
    200 CAVs, 5 RSUs, probe sensing, 48-64 drawn queues'
