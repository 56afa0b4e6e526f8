# The campus as an on-demand service: ride requests arrive as a Poisson process at the west
# campus (pickups) for the east campus (drop-offs), at a rate that keeps 3 CAVs busy but
# not saturated (about half of their time); the dispatcher matches them to CAVs on the
# twin's travel times. Idle CAVs patrol toward stale edges. Traffic as in paper_campus.
name: campus_on_demand
horizon_s: 1500            # [s] 25 min
network:
  source: campus
traffic:
  dt_s: 1.0                # [s]
  n_vehicles: 40           # background vehicles
  warmup_s: 120            # [s]
  phases:
    - {name: normal, start_s: 0}
    - {name: congestion, start_s: 300}
    - {name: post_congestion, start_s: 900}
  volume:                  # background vehicles from time_s on
    - {time_s: 300, n_vehicles: 80}
    - {time_s: 900, n_vehicles: 40}
  incidents:
    - name: main_road_jam
      edges: [[M1, M2], [M2, M3], [M3, M4], [M4, M3], [M3, M2], [M2, M1]]
      start_s: 300
      end_s: 540
      speed_factor: 1.0
      jam_fraction: 0.7
sensing:
  cav_radius_m: 150        # [m]
  rsus:
    - {name: west_gate, node: W12, range_m: 60}
    - {name: east_gate, node: E10, range_m: 60}
    - {name: north_road, node: N3, range_m: 60}
fleet:
  n_cavs: 3
  dwell_s: 10              # [s]
demand:
  mode: on_demand
  pickup_nodes: [W00, W01, W10, W11, W20, W21]
  dropoff_nodes: [E01, E02, E11, E12, E21, E22]
  rate_per_min: 0.45       # [1/min]
  max_wait_s: 600          # [s]
  dispatcher: optimal
  dispatch_interval_s: 10  # [s]
  idle_policy: aoi_patrol
  idle_decision_interval_s: 30  # [s]
routing:
  beta: 0.05               # [1/s]
