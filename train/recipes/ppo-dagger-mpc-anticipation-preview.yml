# A preview policy whose roll and twist are the terrain's alone, learnt from labels that hold only the expert's
# anticipation (#16 item 3):
#   wheelleg train --recipe ppo-dagger-mpc-anticipation-preview --seed SEED
# ppo-dagger-mpc-antisym-preview.yml (a residual on exact's roll and twist; the student's roll and twist command reads
# only the terrain ahead and the robot's mirror-symmetric part) with labels whose roll and twist are exact's plus
# mpc's answer to the asymmetry of the ground ahead (ImitationConfig.anticipation_labels, train/imitation.py: mpc's
# action less its roll and twist with the preview made mirror-symmetric). That recipe's labels held mpc's roll
# feedback less exact's, a function of the robot's roll its student cannot see: it fitted them as a roll command
# wherever the ground is rough across and rolled every one of the 20 unseen hills (MODEL_CARD.md). No counterfactual
# samples: they perturb the robot's antisymmetric values, which this student's roll and twist command does not read
# (and an anticipation label costs one mpc solve more, so a sample costs two). The teacher is today's mpc: the
# eighteenth's, with today's mpc's roll feedback less exact's in its labels, fitted four times worse (round-0 mse
# 0.031 against 0.0073) and was stopped there; anticipation labels hold no roll feedback of the teacher's.
# Tried with seed 1 (2026-12-24, 69 min here; final mse 0.0010 in residual units): the paper course 4.21 / 0.013 deg
# and the hills' max roll 0.82 (exact 1.44), but every hill rolls steadily (RMS 0.121 against exact's 0.025) and the
# diagonal reads 10.44 / 6.18: the labels' own controller (mpc less its roll on level ground ahead, plus exact's)
# pitches and rolls the diagonal 11.30 / 4.91 and rolls the easy hills, since a receding-horizon plan's anticipation
# does not compose with another controller's feedback. Not kept: MODEL_CARD.md, "Recipes tried".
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
  # today's mpc at a 2 s horizon (the 3 s default's QP is half again as big; its figures in
  # docs/benchmark/mpc_model.md: hills RMS 0.045 / 0.012, half exact's, where the earlier students' teacher, with
  # track_weight 0.01 and roll_weight 1, has 0.089 / 0.023, no better than exact, so its students cannot beat exact
  # there); pinned so that the recipe keeps this teacher when mpc's defaults move
  expert_params:
    contact_shift: true
    speed_filter_s: 2.0
    track_weight: 0.3
    roll_weight: 3.0
    horizon_s: 2.0
  rounds: 4
  steps_per_round: 40000
  saturated_weight: 5
  antisymmetric_weight: 10
  anticipation_labels: true
