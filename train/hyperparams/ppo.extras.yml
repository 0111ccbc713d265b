# The project's PPO keys that rl-baselines3-zoo has no key for, beside ppo.yml (read by `wheelleg train` only).
# `mix_envs` adds workers of other env ids to the same VecEnv, so one policy learns the course and the in-situ
# leveling together; `n_envs` of ppo.yml counts the workers of the keyed env only.
WheelLeg-Course-v0:
  mix_envs:
    - id: WheelLeg-InSitu-v0
      n_envs: 2
      env_kwargs:
        case: random
        domain_randomization: true
        termination_penalty: 100.0  # the course workers' training-only shaping (ppo.yml), on every worker
    # one worker on the same terrains without randomisation: the clean, near-symmetric states the benchmark
    # scores (sensor noise alone is 0.1 deg of roll, ten times the paper course's)
    - id: WheelLeg-Course-v0
      n_envs: 1
      env_kwargs:
        terrain: mix
        random_start: true
        max_episode_s: 20.0
        domain_randomization: false
        termination_penalty: 100.0
