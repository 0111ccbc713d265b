# A preview policy as a residual on exact (#16 item 3):
#   wheelleg train --recipe ppo-dagger-mpc-residual-preview --seed SEED
# DAgger imitation of `mpc` into an SB3 PPO policy that sees mpc's terrain preview (180 heights, as in
# ppo-dagger-mpc-preview.yml) and whose output is a residual on `exact`: the robot runs exact's command plus the
# policy's, and the policy learns the difference between mpc's command and exact's (wheelleg.train.imitation, residual
# labels). Where the two agree (the paper course's roll, which exact holds to hundredths) the residual has nothing
# to learn, so a student's weak antisymmetric gain no longer sets the roll: exact's feedback stays in the loop;
# what the residual learns is what mpc does with the preview. Counterfactual samples are labelled by copies of
# mpc and of exact in the same state. Everything else as ppo-dagger-mpc-preview.yml: the training mix of
# train/hyperparams/ppo.yml (the field suite and hills seeds >= 1000 unseen), 4 DAgger rounds of 40,000 env
# steps after the expert round, the mirror, the loss weights; no RL after the imitation.
# Tried with seed 1 (79 min here, cores shared): the paper course's roll halved against ppo-dagger-mpc-preview
# (0.066 against 0.131) and the hills better on all four figures, but the diagonal's max pitch rose to 6.18 deg, so
# it was not kept: policies/ppo-dagger-mpc-preview/MODEL_CARD.md, "Recipes tried".
# Keys are TrainConfig's fields (train/train.py), the imitation section's ImitationConfig's (train/imitation.py);
# `wheelleg train --help` describes each. A flag given with --recipe overrides the recipe's value.
algo: ppo
env_id: WheelLeg-Course-v0
# the policy's output is a residual on exact: twice the speed limit per unit, the heave included, so any command
# mpc gives is one the residual composes (wheelleg.learned.residual.ResidualSpec.residual_for)
residual:
  base: exact
  scale: 2.0
  heave: true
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
  expert: mpc  # today's defaults (3 s horizon, contact shift, speed filter, first-knot and roll weights)
  rounds: 4
  steps_per_round: 40000
  saturated_weight: 5
  antisymmetric_weight: 10
  counterfactual_prob: 0.3
  counterfactual_held: 0.5
