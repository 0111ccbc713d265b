# A preview policy that cannot roll a course that is level across (#16 item 3):
#   wheelleg train --recipe ppo-dagger-mpc-antisym-preview --seed SEED
# ppo-dagger-mpc-roll-residual-preview.yml (the robot runs exact's roll and twist plus the policy's output at twice
# the speed limit per unit, DAgger fitting the residual that composes mpc's command; the same teacher, preview,
# filters, mirror, mix, rounds and loss weights), with the policy's own roll and twist command reading the robot
# only through its mirror-symmetric part (MirrorActorCriticPolicy's antisymmetric_input='symmetric-state',
# train/symmetric.py): the student's antisymmetric command is a function of the terrain ahead (and of the robot's
# symmetric state: pitch, heave, the front-rear differences), so the roll feedback is exact's alone and the student
# only anticipates. On a preview that is mirror-symmetric (the paper course) that command is exactly zero. The
# roll-residual recipe's student, whose antisymmetric command read everything, rolled the paper course 0.213 deg:
# it grew its roll from asymmetries of its own state (MODEL_CARD.md, "Why it rolls the paper course").
# Tried with seed 1 (2026-12-24, 63 min here): the paper course 3.95 / 0.014 deg (the first student under the 0.05
# roll target) and the diagonal 5.80 / 3.55, RMS 0.97 / 0.54 (below exact on all four), but the 20 unseen hills rolled
# on every seed (max 4.50 / 3.02, RMS 0.274 / 0.337 against exact's 3.79 / 1.44, 0.091 / 0.025): a roll command read
# from the terrain alone is triggered wherever the ground is rough across. Not kept: MODEL_CARD.md, "Recipes tried".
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
  policy_kwargs: "dict(net_arch=dict(pi=[256, 256], vf=[128, 128]), log_std_init=-1.0, antisymmetric_input='symmetric-state')"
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
