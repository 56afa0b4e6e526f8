# Approach "team" on grid_incidents: half of the delivery reward is the fleet's (env.rewards.team_delivery),
# no information-gain reward (as campus_incidents_team.yaml).
# MaskablePPO, one network shared by all CAVs, on the benchmark task Grid-Incidents-v0:
# 10x10 two-way grid, 8 CAVs, corner RSUs, 8-12 drawn queues.
#   python train.py --config configs/train/grid_incidents.yaml --out runs/grid_incidents_s0
#   python train.py --config configs/train/grid_incidents.yaml --out runs/grid_incidents_s1 --set seed=1   # >= 3 seeds
# Training draws episode seeds only from the task's train range; evaluations use the first
# evaluation.validation_seeds seeds of its validation range, paired against aoi_shortest_path
# (the tuned rule) on the same seeds; best_model by primary_metric. Test seeds: evaluate.py --suite.
# Budget: about 45 min on 2 cores. Measured on 2 cores shared with other jobs (load 10) by a run of
# 24,576 steps (6 rollouts) of this config without evaluation: 1,255 agent-steps/s, plus about 1.9 s per
# validation episode of the policy; so 2,600,000 steps ~ 35 min + 13 evaluations x 10 seeds
# ~ 4 min (+ the rule once, and ~20 s start-up). On idle cores it runs faster.
scenario: grid_incidents
env_overrides:
  env: {rewards: {delivery: 0.5, team_delivery: 0.5, info_gain: 0.0}}   # defaults 1, 0, 0.0005
max_cycles: null
algorithm: maskable_ppo
n_envs: 4                     # VecEnv slots = 4 x 8 = 32
total_timesteps: 2600000      # [agent-steps]
seed: 0
policy_sharing: shared
primary_metric: total_tasks  # declared before running; the alternative target: disrupted.peak_mean_aoi_s
hyperparameters:
  learning_rate: 0.0003
  n_steps: 128               # rollout = 128 x 32 = 4096 samples
  batch_size: 512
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
  every_steps: 200000
  validation_seeds: 10       # the first N of task.seeds.validation
  baseline: aoi_shortest_path
checkpoint_every_steps: 200000
progress_every_steps: 20000
torch_threads: 1
