# A recipe tried for issue 16 (2026-12-17), not kept: the committed preview policy's recipe
# (ppo-dagger-mpc-preview.yml: DAgger of mpc as it was then, 200,000 env steps) with the wheel loads hidden from the
# student (MirrorMlpPolicy's ignore_fields: the loads and their filtered copies enter its networks as zeros):
#   wheelleg train --recipe train/recipes/ppo-dagger-mpc-noforce-preview.yml --seed 1
# Why: `wheelleg attribute --part antisymmetric` puts 0.886 of the committed student's roll and twist on the paper
# course on the wheel loads (its model card). Seed 1 (84 min beside a CI run; final action mse 0.0065): course-paper
# max pitch / roll 3.81 / 0.21, RMS 0.61 / 0.021; course-diagonal 6.25 / 3.61, RMS 0.87 / 0.46. Its paper-course
# pitch is better than the committed policy's (4.06) and its roll worse (0.131): the roll does not come from the
# loads alone. The model card's "Recipes tried" has the rest.
algo: ppo
env_id: WheelLeg-Course-v0
# the policy's output is the action (ppo.yml's course entry makes it a residual on pid for RL from scratch)
no_residual: true
vec_env: subproc
timesteps: 0
obs_history_s: [0.2, 0.5, 1.0]
env_kwargs:
  terrain_preview: true
  terrain_preview_distances_m: [-0.2, -0.15, -0.1, -0.05, 0.0, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5,
                                0.55, 0.6, 0.65, 0.7, 0.75, 0.8, 0.85, 0.9, 0.95, 1.0, 1.05, 1.1, 1.15, 1.2, 1.25, 1.3,
                                1.35, 1.4, 1.45, 1.5, 1.55, 1.6, 1.65, 1.7, 1.75, 1.8, 1.85, 1.9, 1.95, 2.0]
hyperparams:
  policy_kwargs: "dict(net_arch=dict(pi=[256, 256], vf=[128, 128]), log_std_init=-1.0, ignore_fields=('wheel_force',))"
imitation:
  expert: mpc
  expert_params:
    contact_shift: false
    speed_filter_s: 0.0
    track_weight: 0.01  # mpc's tuning before its first-knot and roll weights (docs/benchmark/mpc_model.md)
    roll_weight: 1.0
    horizon_s: 2.0  # the horizon before 2026-12-16 (3 s since)
  rounds: 4
  steps_per_round: 40000
  saturated_weight: 5
  antisymmetric_weight: 10
  counterfactual_prob: 0.3
  counterfactual_held: 0.5
