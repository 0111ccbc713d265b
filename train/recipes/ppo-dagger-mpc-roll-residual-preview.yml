# A preview policy whose roll stays under exact's feedback (#16 item 3):
#   wheelleg train --recipe ppo-dagger-mpc-roll-residual-preview --seed SEED
# ppo-dagger-mpc-preview.yml (the same teacher, preview, filters, mirror, mix, rounds and loss weights), with the
# policy's output a residual on the left-right antisymmetric part of `exact`'s command (wheelleg.learned.residual,
# part=antisymmetric: exact's roll and twist, (u - M u) / 2): the robot runs exact's roll and twist plus the
# policy's output at twice the speed limit per unit, the heave included, and DAgger fits the residual that composes
# mpc's command. On a course that is level across the base is zero and the policy owns the pitch and heave as the
# committed policy does; when the body rolls, exact's roll feedback acts whatever the student's antisymmetric gain
# (the committed policy's weak mode: a slow roll drift of 0.13 deg on the paper course). The residual on all of
# exact's command (ppo-dagger-mpc-residual-preview.yml) halved that roll but handed the pitch to exact's saturated
# answers (the diagonal's max pitch 6.18 deg against 4.64); this one leaves the pitch to the student.
# Tried with seed 1 (107 min here, cores shared): the paper course's max pitch fell to 3.51 deg (the committed
# policy: 4.06) and the diagonal was 5.06 / 3.45, but the paper course's roll rose to 0.213 and the 20 unseen hills
# were worse on all four figures, so it was not kept: policies/ppo-dagger-mpc-preview/MODEL_CARD.md, "Recipes tried".
# Keys are TrainConfig's fields (train/train.py), the imitation section's ImitationConfig's (train/imitation.py);
# `wheelleg train --help` describes each. A flag given with --recipe overrides the recipe's value.
algo: ppo
env_id: WheelLeg-Course-v0
# the policy's output is a residual on exact's roll and twist: twice the speed limit per unit, the heave included,
# so any command mpc gives is one the residual composes (wheelleg.learned.residual.ResidualSpec.residual_for)
residual:
  base: exact
  scale: 2.0
  heave: true
  part: antisymmetric
vec_env: subproc
timesteps: 0
obs_history_s: [0.2, 0.5, 1.0]
env_kwargs:
  terrain_preview: true
  terrain_preview_distances_m: [-0.2, -0.15, -0.1, -0.05, 0.0, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5,
                                0.55, 0.6, 0.65, 0.7, 0.75, 0.8, 0.85, 0.9, 0.95, 1.0, 1.05, 1.1, 1.15, 1.2, 1.25, 1.3,
                                1.35, 1.4, 1.45, 1.5, 1.55, 1.6, 1.65, 1.7, 1.75, 1.8, 1.85, 1.9, 1.95, 2.0]
hyperparams:
  policy_kwargs: "dict(net_arch=dict(pi=[256, 256], vf=[128, 128]), log_std_init=-1.0)"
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
