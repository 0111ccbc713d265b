# PPO hyper-parameters, rl-baselines3-zoo format (loads in `python -m rl_zoo3.train -conf` unchanged), keyed by
# env id. The project's extras are spelt in zoo's own keys (train/zoo.py):
# - `policy: wheelleg.train.symmetric.MirrorActorCriticPolicy` is MlpPolicy made exactly left-right symmetric
#   (`policy: MlpPolicy` gives the plain one); its `callback` keeps the normalisation statistics symmetric;
# - `vec_env_wrapper: wheelleg.train.zoo.ObservationHistory` appends exponential filters of the observation
#   (learned/history.py) to the policy input;
# - `env_wrapper: wheelleg.train.zoo.ResidualOnController` makes the action a residual on a scripted controller
#   (learned/residual.py); the policy files record it and the loaders compose the same action.
# Workers of other env ids in the same VecEnv (`mix_envs`) have no zoo key: they are in ppo.extras.yml,
# which only `wheelleg train` reads.
WheelLeg-Course-v0:
  n_envs: 2
  n_timesteps: 1024000  # 10 x 102,400; the learning rate decays to 0 over it (rl-design.md, sec. 14)
  policy: wheelleg.train.symmetric.MirrorActorCriticPolicy
  callback: wheelleg.train.zoo.SymmetriseObsRms
  # exponential filters of the observation appended to the policy input (learned/history.py)
  vec_env_wrapper:
    - wheelleg.train.zoo.ObservationHistory:
        taus_s: [0.2, 0.5, 1.0]
  # the action is a residual on pid (wheelleg.learned.residual): the policy's output, without its heave and at half the
  # speed limit, is added to pid's command. From scratch with the plain action, PPO was at 2.9 deg RMS pitch on the
  # paper course after 2M steps and drove its body onto the ground; with the residual on the paper's pid 0.98
  # (3 seeds, 3.07M steps; pid 0.97), beating pid on the diagonal and the hills only (docs/rl-design.md, sections
  # 11-12). The base pid centres the legs' mean stroke and releases at 0.02 deg: on it, 3 seeds x 1.02M steps beat
  # pid on all three (IQM; the paper course's gain is the base's; section 13). wheelleg train wraps every worker, the
  # mix workers too.
  env_wrapper:
    - wheelleg.train.zoo.ResidualOnController:
        base: pid
        scale: 0.5
        # pid with its stroke-centring heave (1 s) and a 0.05 / 0.02 deg engage / release threshold
        base_params:
          centre_stroke_s: 1.0
          engage_rad: 0.000872665
          release_rad: 0.000349066
  normalize: "{'norm_obs': True, 'norm_reward': True}"
  n_steps: 1024
  batch_size: 512
  n_epochs: 10
  gamma: 0.99
  gae_lambda: 0.95
  # zoo's linear decay to 0 at n_timesteps: with a constant 3e-4, resumed to 2,048,000 steps, one seed of three
  # destabilised, and the seeds spread wider at 1,024,000 (rl-design.md, sections 13 and 14)
  learning_rate: lin_3e-4
  clip_range: 0.2
  ent_coef: 0.0
  max_grad_norm: 0.5
  # preview_size: the 36 preview values that end the input, which the mirror permutes by wheel (zoo needs it here;
  # wheelleg train sets it from the env's preview)
  policy_kwargs: "dict(net_arch=dict(pi=[128, 128], vf=[128, 128]), log_std_init=-1.0, preview_size=36)"
  env_kwargs:
    terrain: mix
    random_start: true
    max_episode_s: 20.0
    domain_randomization: true
    # the ground 0-2 m ahead of each wheel (36 values; the mix workers get the same): without it the return
    # depends on terrain the policy and its critic cannot see: at 1M steps the paper course's RMS pitch was twice
    # that with it (4.67 against 2.41 deg; docs/rl-design.md, section 10)
    terrain_preview: true
    terrain_preview_distances_m: [0.0, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 1.75, 2.0]
    # training-only shaping: a terminated episode (body strike, tip-over) costs more than the tilted steps it
    # saves (docs/rl-design.md, section 10)
    termination_penalty: 100.0
WheelLeg-InSitu-v0:
  n_envs: 4
  n_timesteps: !!float 5e5
  policy: wheelleg.train.symmetric.MirrorActorCriticPolicy
  callback: wheelleg.train.zoo.SymmetriseObsRms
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
