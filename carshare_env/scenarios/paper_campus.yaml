# The paper's simulation on the hand-made campus: 3 CAVs serve repeated tasks from the
# west campus (pickups) to the east campus (drop-offs) among random background traffic.
# Congestion (5-15 min): background traffic doubles, and an incident leaves a standing
# queue (70 % of capacity) on the middle of the main road, which no RSU covers, from 5 to
# 9 min. A router that ignores AoI keeps the jam it last saw and keeps taking the detour
# long after the road has cleared; with AoI decay an empty CAV goes back to look.
# Chosen on tuning seeds 1000-1019 (docs/results.md); reported seeds start at 0.
name: paper_campus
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
  mode: repeated
  pickup_nodes: [W00, W01, W10, W11, W20, W21]
  dropoff_nodes: [E01, E02, E11, E12, E21, E22]
routing:
  beta: 0.05               # [1/s]
evaluation:
  paper_reference: true    # summary.md prints the paper's Tables III/IV rows beside ours
