# The recipe of the committed policy policies/ppo-dagger-exact (its model card; that run was seed 11):
#   wheelleg train --recipe ppo-dagger-exact --seed 11
# DAgger imitation of the exact solver (with a twist integral that leaks over 1 s) into an SB3 PPO policy that is
# left-right symmetric by construction (MirrorMlpPolicy, from train/hyperparams/ppo.yml) and sees 0.2 / 0.5 / 1 s
# filters of its input, with one counterfactual (asymmetrically perturbed) sample per worker step and a
# counterfactual pair at every second one; no RL after the imitation (timesteps 0).
# Keys are TrainConfig's fields (train/train.py), the imitation section's ImitationConfig's (train/imitation.py);
# `wheelleg train --help` describes each. A flag given with --recipe overrides the recipe's value.
algo: ppo
env_id: WheelLeg-Course-v0
# the policy's output is the action (ppo.yml's course entry makes it a residual on pid for RL from scratch)
no_residual: true
vec_env: subproc
timesteps: 0
obs_history_s: [0.2, 0.5, 1.0]
hyperparams:
  policy_kwargs: "dict(net_arch=dict(pi=[256, 256], vf=[128, 128]), log_std_init=-1.0)"
imitation:
  expert: exact
  expert_params: {twist_integral_leak_s: 1.0}
  rounds: 5
  steps_per_round: 40000
  saturated_weight: 5
  antisymmetric_weight: 10
  counterfactual_prob: 1.0
  counterfactual_held: 0.5
  pair_prob: 0.5
  pair_weight: 3
