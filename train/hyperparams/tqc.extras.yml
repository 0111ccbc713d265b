# The project's TQC keys that rl-baselines3-zoo has no key for, beside tqc.yml (read by
# `wheelleg train` only): workers of other env ids in the same VecEnv.
WheelLeg-Course-v0:
  mix_envs:
    - id: WheelLeg-InSitu-v0
      n_envs: 2
      env_kwargs:
        case: random
        domain_randomization: true
        termination_penalty: 100.0  # as on the course workers (tqc.yml)
    - id: WheelLeg-Course-v0  # one worker without randomisation, as in ppo.extras.yml
      n_envs: 1
      env_kwargs:
        terrain: mix
        random_start: true
        max_episode_s: 20.0
        domain_randomization: false
        termination_penalty: 100.0
