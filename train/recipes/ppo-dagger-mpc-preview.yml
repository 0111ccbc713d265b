# The recipe of the committed preview policy policies/ppo-dagger-mpc-preview (its model card gives the seed):
#   wheelleg train --recipe ppo-dagger-mpc-preview --seed SEED
# DAgger imitation of `mpc` (the receding-horizon controller with terrain preview) into an SB3 PPO policy that sees
# the same preview as its teacher: the env's terrain_preview at mpc's distances (-0.2 to 2.0 m every 0.05 m ahead
# of each wheel, 180 values), which passes the 0.2 / 0.5 / 1 s observation filters unfiltered at the end of the
# input (learned/history.py). The policy is left-right symmetric by construction (MirrorMlpPolicy, from
# train/hyperparams/ppo.yml; the mirror swaps the preview by wheel). Training terrains: the "mix" of ppo.yml
# (paper, paper-diagonal, hills with seeds < 1000); the field suite and hills seeds >= 1000 stay unseen.
# Counterfactual samples (a visited observation with a random left-right asymmetry, labelled by a copy of mpc in
# the same state) at 0.3 per worker step, half of them held; no counterfactual pairs: a copy's OSQP iterates differ
# from the controller's, which moves its heave answer by ~0.01 (tests/test_mpc.py), and a pair's derivative
# divides that by a small perturbation. No RL after the imitation (timesteps 0).
# The teacher is mpc as it was when the committed policy was learnt: before its model gained the contact's move
# along the track and the low-passed speed and before its first-knot and roll weights (docs/benchmark/mpc_model.md),
# and before its 3 s horizon, so expert_params set all five as they were and the recipe still reproduces that
# policy. With the improved mpc as the teacher (--imitation-expert-params contact_shift=True speed_filter_s=2.0 shift_slope_max_deg=89, seed 1) the
# student was no better: see the model card's runs tried.
# Keys are TrainConfig's fields (train/train.py), the imitation section's ImitationConfig's (train/imitation.py);
# `wheelleg train --help` describes each. A flag given with --recipe overrides the recipe's value.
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
