# QMIX victim teams (sb3_marlsec.marl.QMIX, Rashid et al. 2018) on SMAX. Keyed by env name; `default` applies
# to every env and is overridden key by key. Algorithm keys are QMIXConfig fields; run keys: n_timesteps,
# eval_freq, eval_episodes, checkpoint_freq, env_kwargs. Defaults follow PyMARL's qmix.yaml for SMAC (lr 5e-4,
# gamma 0.99, batch 32 episodes, buffer 5000 episodes, target copy every 200 episodes, epsilon 1 -> 0.05 over
# 50k steps, GRU 64, mixing embed 32, hypernet embed 64, grad clip 10), with 8 battles stepped at once, except
# lr 5e-5 (JaxMARL's QMIX on SMAX; at 5e-4 Q_tot overestimated and the greedy return collapsed to 0.01 within
# 60k steps) and epsilon annealed over 100k steps.
default:
  n_timesteps: 1500000
  eval_freq: 20000
  eval_episodes: 200
  checkpoint_freq: 50000
  hidden: 64
  mixing_embed: 32
  hypernet_embed: 64
  lr: 0.00005
  gamma: 0.99
  batch_size: 32
  buffer_size: 5000
  target_update_interval: 200
  epsilon_start: 1.0
  epsilon_finish: 0.05
  epsilon_anneal_steps: 100000
  grad_clip: 10.0
  n_envs: 8
  updates_per_round: 1
  learning_starts: 32
  max_steps: 100
smax_3m: {}
