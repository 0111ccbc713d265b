# TD3 hyper-parameters, rl-baselines3-zoo format (loads in `rl_zoo3.train -conf` unchanged): keyed by
# env id; the course's mix_envs workers are in td3.extras.yml (`wheelleg train` only).
# Set up to be practical on a 2-core CPU: one gradient step every 8 env steps on 4 workers
# (train_freq 2 per worker x 4 workers = 8 transitions per update), small batch, small nets.
WheelLeg-Course-v0:
  n_envs: 2
  n_timesteps: !!float 2e5
  policy: MlpPolicy
  # the action and observation of PPO's and SAC's course entries (ppo.yml, sac.yml): a residual on pid with its
  # stroke-centring heave, observation filters, the preview (before 2026-12-17: the plain action, no preview)
  vec_env_wrapper:
    - wheelleg.train.zoo.ObservationHistory:
        taus_s: [0.2, 0.5, 1.0]
  env_wrapper:
    - wheelleg.train.zoo.ResidualOnController:
        base: pid
        scale: 0.5
        base_params:
          centre_stroke_s: 1.0
          engage_rad: 0.000872665
          release_rad: 0.000349066
  normalize: "{'norm_obs': True, 'norm_reward': False}"
  learning_rate: !!float 7.3e-4
  buffer_size: 300000
  batch_size: 256
  learning_starts: 5000
  train_freq: 2
  gradient_steps: 1
  gamma: 0.99
  tau: 0.02
  noise_type: normal
  noise_std: 0.1
  policy_kwargs: "dict(net_arch=[128, 128])"
  env_kwargs:
    terrain: mix
    random_start: true
    max_episode_s: 20.0
    domain_randomization: true
    terrain_preview: true
    terrain_preview_distances_m: [0.0, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 1.75, 2.0]
    termination_penalty: 100.0  # training-only shaping (docs/rl-design.md, section 10)
WheelLeg-InSitu-v0:
  n_envs: 4
  # at 100k the roll ended at 0.16-0.32 deg on 3 of 5 seeds; at 300k every final error is within 0.12 deg and 4 of
  # 5 seeds settle within 1.2 x the speed-limit minimum (seed 1: 1.25 x)
  # (docs/rl-design.md, section 11)
  n_timesteps: !!float 3e5
  policy: MlpPolicy
  normalize: "{'norm_obs': True, 'norm_reward': False}"
  learning_rate: !!float 7.3e-4
  buffer_size: 200000
  batch_size: 256
  learning_starts: 2000
  train_freq: 2
  gradient_steps: 1
  gamma: 0.99
  tau: 0.02
  noise_type: normal
  noise_std: 0.1
  policy_kwargs: "dict(net_arch=[128, 128])"
  env_kwargs:
    case: random
