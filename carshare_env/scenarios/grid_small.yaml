# A 6x6 two-way Manhattan grid with 4 CAVs, 4 RSUs and a mid-episode incident.
name: grid_small
horizon_s: 900
network:
  source: grid
  grid: {rows: 6, cols: 6, block_m: 100.0, lanes: 1, speed_mps: 13.9, two_way: true}
traffic:
  n_vehicles: 80
  warmup_s: 60
  phases:
    - {name: normal, start_s: 0}
    - {name: congestion, start_s: 300}
    - {name: post_congestion, start_s: 600}
  incidents:
    - name: central_jam
      edges: [[14, 15], [15, 14], [15, 16], [16, 15], [20, 21], [21, 20]]
      start_s: 300
      end_s: 600
      speed_factor: 0.5
      jam_fraction: 0.8
sensing:
  cav_radius_m: 100
  rsus:
    - {node: 0, range_m: 60}
    - {node: 5, range_m: 60}
    - {node: 30, range_m: 60}
    - {node: 35, range_m: 60}
fleet:
  n_cavs: 4
demand:
  mode: repeated
routing:
  beta: 0.02
