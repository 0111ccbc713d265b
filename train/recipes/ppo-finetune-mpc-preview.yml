# PPO fine-tuning of the committed preview policy (#16 item 3: "DAgger of mpc, then RL fine-tuning"), from the
# repository's root:
#   wheelleg train --recipe ppo-finetune-mpc-preview --seed SEED --allow-pickle
# The committed policy's env, preview, filters and network (train/recipes/ppo-dagger-mpc-preview.yml without its
# imitation), started from its weights and statistics (init_from; its vecnormalize.pkl is a pickle, hence
# --allow-pickle), the value function trained alone for the first 60,000 steps (critic_warmup_steps; the DAgger fit
# leaves it untrained), then PPO at a tenth of ppo.yml's learning rate from the action sd imitation left (0.08).
# Tried with seed 1 (2026-12-24, 10 min here, 511 steps/s): the paper course 4.33 / 0.281, RMS 0.66 / 0.023 (the
# policy's 4.06 / 0.131); the diagonal 4.85 / 3.34, RMS 0.92 / 0.45 (4.64 / 3.58, 0.77 / 0.44); the 20 unseen hills
# 3.72 / 2.02, RMS 0.133 / 0.054 (3.91 / 1.66, 0.126 / 0.047; exact 3.79 / 1.44, 0.091 / 0.025); in situ 0.036 deg at
# most. The env's reward did not lead 240,000 steps of PPO towards the targets: not kept (MODEL_CARD.md).
algo: ppo
env_id: WheelLeg-Course-v0
# the policy's output is the action (ppo.yml's course entry makes it a residual on pid for RL from scratch)
no_residual: true
vec_env: subproc
timesteps: 300000
init_from: policies/ppo-dagger-mpc-preview/model.zip
critic_warmup_steps: 60000
obs_history_s: [0.2, 0.5, 1.0]
env_kwargs:
  terrain_preview: true
  terrain_preview_distances_m: [-0.2, -0.15, -0.1, -0.05, 0.0, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5,
                                0.55, 0.6, 0.65, 0.7, 0.75, 0.8, 0.85, 0.9, 0.95, 1.0, 1.05, 1.1, 1.15, 1.2, 1.25, 1.3,
                                1.35, 1.4, 1.45, 1.5, 1.55, 1.6, 1.65, 1.7, 1.75, 1.8, 1.85, 1.9, 1.95, 2.0]
hyperparams:
  policy_kwargs: "dict(net_arch=dict(pi=[256, 256], vf=[128, 128]), log_std_init=-1.0)"
  learning_rate: 3.0e-5
