# MaskablePPO (sb3-contrib) with one network shared by all CAVs on the paper's campus.
#   python train.py --config configs/train/maskable_ppo_paper.yaml --out runs/mppo_paper
# Steps are SB3 steps = agent-steps: one env step of one copy counts fleet.n_cavs (3 here).
# A paper_campus episode is ~100 env steps (~15 s of simulated time each), i.e. 300 agent-steps.
scenario: paper_campus
env_overrides: {}            # nested env config overrides, e.g. {routing: {beta: 0.02}}
max_cycles: null             # env steps per training episode (null: the 1500 s horizon)
algorithm: maskable_ppo
n_envs: 4                    # env copies -> 4 x 3 = 12 VecEnv slots
total_timesteps: 150000      # budget decided later; --total-timesteps overrides
seed: 0
policy_sharing: shared       # role_conditioned: + CAV one-hot in the observation; independent: one model per CAV
hyperparameters:
  learning_rate: 0.0003
  n_steps: 256               # per slot: rollout = 256 x 12 = 3072 samples
  batch_size: 256            # 12 minibatches per epoch
  n_epochs: 10
  gamma: 0.99                # per env step (~15 s): a horizon of ~25 min
  gae_lambda: 0.95
  ent_coef: 0.01
  vf_coef: 0.5
  max_grad_norm: 0.5
  clip_range: 0.2
  policy_kwargs:
    net_arch: [64, 64]
evaluation:
  every_steps: 20000
  seeds: [100, 101, 102]     # held out: the README reports seeds 0-4, the scenario was tuned on 1000-1019
  metric: congestion.peak_mean_aoi_s
  mode: min
checkpoint_every_steps: 20000
progress_every_steps: 5000
torch_threads: 1             # small nets next to a single-threaded env: 1 thread is fastest on 2 cores
