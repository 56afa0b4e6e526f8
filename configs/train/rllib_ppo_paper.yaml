# RLlib PPO (new API stack) with one masked module shared by all CAVs on the paper's campus.
#   python train.py --engine rllib --config configs/train/rllib_ppo_paper.yaml --out runs/rllib_ppo_paper
#   ... --address ray://HEAD:10001 --num-env-runners 16     # on a Ray cluster
# Steps are agent-steps, as with SB3: one env step counts fleet.n_cavs (3 here).
# A paper_campus episode is ~100 env steps (~15 s of simulated time each), i.e. 300 agent-steps.
engine: rllib
scenario: paper_campus
env_overrides: {}            # nested env config overrides, e.g. {routing: {beta: 0.02}}
max_cycles: null             # env steps per training episode (null: the 1500 s horizon)
algorithm: ppo
total_timesteps: 150000      # [agent steps]; --total-timesteps overrides
seed: 0
num_env_runners: 1           # remote sampling actors (--num-env-runners overrides; 0: sample in the driver)
num_envs_per_env_runner: 4   # env copies per env runner (vectorised inference: faster than more runners on 2 cores)
num_cpus_per_env_runner: 1
num_learners: 0              # 0: the learner runs in the driver
policy_sharing: shared       # independent: one module (own weights) per CAV
hyperparameters:
  lr: 0.0003
  train_batch_size: 3072     # [agent steps] per iteration (as SB3's 256 x 12 rollout)
  minibatch_size: 256
  num_epochs: 10
  gamma: 0.99                # per env step (~15 s): a horizon of ~25 min
  lambda_: 0.95
  entropy_coeff: 0.01
  vf_loss_coeff: 0.5
  clip_param: 0.2
  vf_clip_param: 10.0
  grad_clip: 0.5
  kl_coeff: 0.0              # no KL penalty (clipping only, as SB3's PPO)
  kl_target: 0.01
  fcnet_hiddens: [64, 64]
  fcnet_activation: tanh
  vf_share_layers: false     # separate policy and value nets, as SB3's MultiInputPolicy
evaluation:
  every_steps: 20000
  seeds: [100, 101, 102]     # held out: the README reports seeds 0-4, the scenario was tuned on 1000-1019
  metric: congestion.peak_mean_aoi_s
  mode: min
checkpoint_every_steps: 20000
progress_every_steps: 5000
torch_threads: 1
