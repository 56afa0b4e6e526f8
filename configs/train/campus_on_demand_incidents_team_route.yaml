# Approach "team_route" on campus_on_demand_incidents: the "team" rewards (half of the delivery
# reward is the fleet's, no information gain) with the route-AoI observation features.
# MaskablePPO, one network shared by all CAVs, on the benchmark task Campus-OnDemand-Incidents-v0:
# on-demand requests on the campus, idle CAVs are agents, 6-10 drawn queues.
#   python train.py --config configs/train/campus_on_demand_incidents.yaml --out runs/campus_on_demand_incidents_s0
#   python train.py --config configs/train/campus_on_demand_incidents.yaml --out runs/campus_on_demand_incidents_s1 --set seed=1   # >= 3 seeds
# Training draws episode seeds only from the task's train range; evaluations use the first
# evaluation.validation_seeds seeds of its validation range, paired against aoi_shortest_path
# (the tuned rule) on the same seeds; best_model by primary_metric. Test seeds: evaluate.py --suite.
# Budget: about 45 min on 2 cores. Measured on 2 cores shared with other jobs (load 10) by a run of
# 18,432 steps (6 rollouts) of this config without evaluation: 306 agent-steps/s (353 after the task
# dropped its RSU), plus about 1.4 s per validation episode of the policy; so 600,000 steps ~ 33 min + 12 evaluations x 20 seeds
# ~ 6 min (+ the rule once, and ~20 s start-up). On idle cores it runs faster.
scenario: campus_on_demand_incidents
env_overrides:
  env: {rewards: {delivery: 0.5, team_delivery: 0.5, info_gain: 0.0}}   # defaults 1, 0, 0.0005
  observation: {features: route_aoi}
max_cycles: null
algorithm: maskable_ppo
n_envs: 4                     # VecEnv slots = 4 x 3 = 12
total_timesteps: 600000      # [agent-steps]
seed: 0
policy_sharing: shared
primary_metric: total_tasks  # declared before running; the alternative target: disrupted.peak_mean_aoi_s
hyperparameters:
  learning_rate: 0.0003
  n_steps: 256               # rollout = 256 x 12 = 3072 samples
  batch_size: 256
  n_epochs: 10
  gamma: 0.99                # per env step
  gamma_per_s: null          # e.g. 0.999: discount per simulated second instead
  gae_lambda: 0.95
  ent_coef: 0.01
  vf_coef: 0.5
  max_grad_norm: 0.5
  clip_range: 0.2
  policy_kwargs:
    net_arch: [64, 64]
evaluation:
  every_steps: 50000
  validation_seeds: 20       # the first N of task.seeds.validation
  baseline: aoi_shortest_path
checkpoint_every_steps: 50000
progress_every_steps: 20000
torch_threads: 1
