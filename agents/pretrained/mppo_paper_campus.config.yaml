scenario: paper_campus
env_overrides: {}
max_cycles: null
algorithm: maskable_ppo
n_envs: 4
total_timesteps: 600000
seed: 0
hyperparameters:
  learning_rate: 0.0003
  n_steps: 256
  batch_size: 256
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  ent_coef: 0.01
  vf_coef: 0.5
  max_grad_norm: 0.5
  clip_range: 0.2
  policy_kwargs:
    net_arch:
    - 64
    - 64
evaluation:
  every_steps: 50000
  seeds:
  - 100
  - 101
  - 102
  - 103
  - 104
  metric: congestion.peak_mean_aoi_s
  mode: min
checkpoint_every_steps: 50000
independent: false
progress_every_steps: 5000
torch_threads: 1
