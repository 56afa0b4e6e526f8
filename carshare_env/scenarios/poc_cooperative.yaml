# The paper's PoC 2 (Table II), cooperative path planning. Two loaded CAVs drive from the
# west campus (W11) to the east campus (E11). The front CAV (cav_0) takes the usual
# shortest route on the static map and meets a queue on the main road that the twin does
# not know in advance (no RSU covers it). The rear CAV (cav_1) starts 60 s later toward
# the same destination, either on the static map too ("ego": free_flow_shortest_path) or on
# the twin that the front CAV updated ("cooperative": shortest_path).
#   python evaluate.py --scenario poc_cooperative --policies free_flow_shortest_path,shortest_path
# mean_travel_time_s in metrics.json is the rear CAV's trip time.
name: poc_cooperative
horizon_s: 600             # [s]
network:
  source: campus
traffic:
  n_vehicles: 40
  warmup_s: 120            # [s]
  phases:
    - {name: normal, start_s: 0}
  incidents:
    - name: main_road_queue
      edges: [[M1, M2], [M2, M3], [M3, M4], [M4, M3], [M3, M2], [M2, M1]]
      start_s: 0
      end_s: 600
      speed_factor: 1.0
      jam_fraction: 0.7
sensing:
  cav_radius_m: 150        # [m]
  rsus:
    - {name: west_gate, node: W12, range_m: 60}
    - {name: east_gate, node: E10, range_m: 60}
    - {name: north_road, node: N3, range_m: 60}
fleet:
  n_cavs: 2
  start_nodes: [W11, W11]
demand:
  mode: scripted
  trips:
    - {cav: 0, pickup: W11, dropoff: E11, start_s: 0, start_loaded: true}
    - {cav: 1, pickup: W11, dropoff: E11, start_s: 60, start_loaded: true}
env:
  transport_control: policy  # the routing strategy applies to the passenger trip
evaluation:
  policy_map: {cav_0: free_flow_shortest_path}  # the front CAV, in both runs
  travel_time_cavs: [1]                         # report the rear CAV's trip
