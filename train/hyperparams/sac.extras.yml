# The project's SAC keys that rl-baselines3-zoo has no key for, beside sac.yml (read by
# `wheelleg train` only): workers of other env ids in the same VecEnv.
WheelLeg-Course-v0:
  mix_envs:
    - id: WheelLeg-InSitu-v0
      n_envs: 2
      env_kwargs:
        case: random
        domain_randomization: true
