# PPO of a residual on mpc with the terrain preview (#16 item 3: "learnt however works best"), from the repository's
# root:
#   wheelleg train --recipe ppo-residual-mpc-preview --seed SEED
# The policy's action is a residual on mpc (learned/residual.py): mpc's command (today's defaults, 3 s horizon; it
# reads the same 45-point preview, -0.2 to 2.0 m ahead of each wheel, from the observation) plus the policy's output
# at a quarter of the speed limit, without heave. The network starts at a zero mean (SB3's action head), so the
# untrained policy is mpc, and PPO learns on the course mix (ppo.yml's course entry: domain randomisation, random
# starts, the mirror-equivariant policy) what to add to it from the env's reward.
# Seed 1 (2026-12-24, 71 min here, 189 steps/s) is policies/ppo-residual-mpc-preview: the return stayed flat and
# the learnt part moves mpc's figures by hundredths (paper course 3.28 / 0.032 against mpc's 3.23 / 0.015; diagonal
# 4.63 / 2.57 against 4.59 / 2.62; 20 unseen hills 2.27 / 0.24, RMS 0.045 / 0.012 against 2.25 / 0.24, 0.044 /
# 0.012); it meets issue 16's item 3 targets as mpc does (its MODEL_CARD.md).
algo: ppo
env_id: WheelLeg-Course-v0
residual:
  base: mpc
  scale: 0.25
  heave: false
vec_env: subproc
timesteps: 800000
obs_history_s: [0.2, 0.5, 1.0]
env_kwargs:
  terrain_preview: true
  terrain_preview_distances_m: [-0.2, -0.15, -0.1, -0.05, 0.0, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5,
                                0.55, 0.6, 0.65, 0.7, 0.75, 0.8, 0.85, 0.9, 0.95, 1.0, 1.05, 1.1, 1.15, 1.2, 1.25, 1.3,
                                1.35, 1.4, 1.45, 1.5, 1.55, 1.6, 1.65, 1.7, 1.75, 1.8, 1.85, 1.9, 1.95, 2.0]
hyperparams:
  policy_kwargs: "dict(net_arch=dict(pi=[128, 128], vf=[128, 128]), log_std_init=-1.5)"
  learning_rate: lin_1e-4
