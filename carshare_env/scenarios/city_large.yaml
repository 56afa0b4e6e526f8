# City scale: a 100x100 two-way grid (10,000 intersections), 200 CAVs and 10,000
# background vehicles; repeated tasks among 50 hub intersections.
name: city_large
horizon_s: 600
network:
  source: grid
  grid: {rows: 100, cols: 100, block_m: 100.0, lanes: 1, speed_mps: 13.9, two_way: true}
traffic:
  n_vehicles: 10000
  warmup_s: 0
  phases:
    - {name: normal, start_s: 0}
    - {name: congestion, start_s: 200}
    - {name: post_congestion, start_s: 400}
  incidents:
    - name: arterial_jam
      edges: [[5050, 5051], [5051, 5052], [5052, 5053], [5053, 5054], [5054, 5055]]
      start_s: 200
      end_s: 400
      speed_factor: 0.5
      jam_fraction: 0.8
sensing:
  cav_radius_m: 150
  rsus:
    - {node: 0, range_m: 100}
    - {node: 99, range_m: 100}
    - {node: 9900, range_m: 100}
    - {node: 9999, range_m: 100}
    - {node: 5050, range_m: 100}
fleet:
  n_cavs: 200
demand:
  mode: repeated
  pickup_nodes: [202, 1010, 1818, 2626, 3434, 4242, 5050, 5858, 6666, 7474, 8282, 9090, 9797,
                 2020, 4040, 6060, 8080, 2080, 8020, 4060, 6040, 1090, 9010, 3070, 7030]
  dropoff_nodes: [505, 1515, 2525, 3535, 4545, 5555, 6565, 7575, 8585, 9595, 1585, 8515,
                  3050, 5030, 7050, 5070, 2550, 7550, 5025, 5075, 1050, 9050, 5010, 5090, 4949]
routing:
  beta: 0.02
