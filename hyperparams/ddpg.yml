# DDPG attackers on G_m (SB3 2.2.1). Keyed by env name; `default` applies to every env and is
# overridden key by key. Keys are SB3 DDPG arguments, plus noise_type/noise_std (rl-baselines3-zoo style),
# plus the run keys of `marlsec train` (n_timesteps: G_m decisions; eval_freq, eval_episodes on validation
# seeds; checkpoint_freq).
default:
  n_timesteps: 20000
  eval_freq: 5000
  eval_episodes: 50
  checkpoint_freq: 5000
  policy: MlpPolicy
  learning_rate: 0.001
  buffer_size: 100000
  learning_starts: 500
  batch_size: 256
  tau: 0.01
  gamma: 0.95
  train_freq: 1
  gradient_steps: 1
  noise_type: normal
  noise_std: 0.2
  policy_kwargs:
    net_arch: [64, 64]
simple_spread_v3: {}
simple_adversary_v3: {}
