name: poc_cooperative
horizon_s: 600.0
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
  n_vehicles: 40
  volume: []
  incidents:
  - name: main_road_queue
    edges:
    - - M1
      - M2
    - - M2
      - M3
    - - M3
      - M4
    - - M4
      - M3
    - - M3
      - M2
    - - M2
      - M1
    start_s: 0.0
    end_s: 600.0
    speed_factor: 1.0
    capacity_factor: 1.0
    jam_fraction: 0.7
  phases:
  - name: normal
    start_s: 0.0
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
  - name: east_gate
    node: E10
    x_m: null
    y_m: null
    range_m: 60.0
    edges: null
  - name: north_road
    node: N3
    x_m: null
    y_m: null
    range_m: 60.0
    edges: null
  cav_radius_m: 150.0
  miss_prob: 0.0
  delay_s: 0.0
  aoi_edges: all
fleet:
  n_cavs: 2
  start_nodes:
  - W11
  - W11
  dwell_s: 10.0
demand:
  mode: scripted
  pickup_nodes: null
  pickup_weights: null
  dropoff_nodes: null
  dropoff_weights: null
  trips:
  - cav: 0
    pickup: W11
    dropoff: E11
    start_s: 0.0
    start_loaded: true
  - cav: 1
    pickup: W11
    dropoff: E11
    start_s: 60.0
    start_loaded: true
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
  transport_control: policy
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
  policy_map:
    cav_0: free_flow_shortest_path
  travel_time_cavs:
  - 1
  paper_reference: false
task: null
