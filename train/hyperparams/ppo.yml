# PPO hyper-parameters, rl-baselines3-zoo format: keyed by env id. `MirrorMlpPolicy` (train/symmetric.py) is
# MlpPolicy made exactly left-right symmetric; `policy: MlpPolicy` gives the plain one.
# `mix_envs` (our extension) adds workers of other env ids to the same VecEnv, so one policy learns the
# course and the in-situ leveling together; `n_envs` counts the workers of the keyed env only.
WheelLeg-Course-v0:
  n_envs: 2
  n_timesteps: !!float 1.5e6
  policy: MirrorMlpPolicy
  # exponential filters of the observation appended to the policy input (baselines/history.py)
  obs_history_s: [0.2, 0.5, 1.0]
  normalize: "{'norm_obs': True, 'norm_reward': True}"
  n_steps: 1024
  batch_size: 512
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: !!float 3e-4
  clip_range: 0.2
  ent_coef: 0.0
  max_grad_norm: 0.5
  policy_kwargs: "dict(net_arch=dict(pi=[128, 128], vf=[128, 128]), log_std_init=-1.0)"
  env_kwargs:
    terrain: mix
    random_start: true
    max_episode_s: 20.0
    domain_randomization: true
  mix_envs:
    - id: WheelLeg-InSitu-v0
      n_envs: 2
      env_kwargs:
        case: random
        domain_randomization: true
    # one worker on the same terrains without randomisation: the clean, near-symmetric states the benchmark
    # scores (sensor noise alone is 0.1 deg of roll, ten times the paper course's)
    - id: WheelLeg-Course-v0
      n_envs: 1
      env_kwargs:
        terrain: mix
        random_start: true
        max_episode_s: 20.0
        domain_randomization: false
WheelLeg-InSitu-v0:
  n_envs: 4
  n_timesteps: !!float 5e5
  policy: MirrorMlpPolicy
  normalize: "{'norm_obs': True, 'norm_reward': True}"
  n_steps: 512
  batch_size: 256
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  learning_rate: !!float 3e-4
  clip_range: 0.2
  ent_coef: 0.0
  policy_kwargs: "dict(net_arch=dict(pi=[128, 128], vf=[128, 128]), log_std_init=-1.0)"
  env_kwargs:
    case: random
