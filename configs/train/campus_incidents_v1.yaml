# Rung 1 of the carshare-v1 learner ladder ("plain"): MaskablePPO, one network shared by all CAVs,
# on the benchmark task Campus-Incidents-v1 (scenario campus_incidents_v1: the paper's campus,
# 3 CAVs, 8-12 drawn standing queues per episode; the policy routes every CAV, empty or loaded,
# and observes the per-exit route-risk features). A delivery reward: no information-gain term.
#   python train.py --config configs/train/campus_incidents_v1.yaml --out runs/learn_v1/plain_s0
#   python train.py --config configs/train/campus_incidents_v1.yaml --out runs/learn_v1/plain_s1 --set seed=1
# Training draws episode seeds only from the task's train range (1000+); evaluations use the first
# evaluation.validation_seeds seeds of its validation range (500-599), paired against
# aoi_shortest_path (the tuned rule) on the same v1 task; best_model by deliveries.
# Budget: sized for <= 8 min from a 9,216-step run (~450 agent-steps/s, load 4.4); two runs at once
# with other jobs (load 4.5-7) took 10.4 min (plain) and 20.7 min (diagnostic_truth, beside
# evaluations): docs/learned.md, "carshare-v1: first rungs (Campus)".
scenario: campus_incidents_v1
env_overrides:
  env: {rewards: {info_gain: 0.0}}   # default 0.0005 [1/s of AoI reset]: deliveries, pickups, time only
max_cycles: null
algorithm: maskable_ppo
n_envs: 4                     # VecEnv slots = 4 x 3 = 12
total_timesteps: 150000       # [agent-steps] (49 rollouts of 3072)
seed: 0
policy_sharing: shared
primary_metric: total_tasks  # declared before running
hyperparameters:
  learning_rate: 0.0003
  n_steps: 256               # rollout = 256 x 12 = 3072 samples
  batch_size: 256
  n_epochs: 10
  gamma: 0.99                # per env step
  gamma_per_s: null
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
progress_every_steps: 10000
torch_threads: 1
