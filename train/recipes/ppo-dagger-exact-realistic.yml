# The recipe of the committed policy policies/ppo-dagger-exact-realistic (its model card; that run was seed 11):
#   wheelleg train --recipe ppo-dagger-exact-realistic --seed 11
# ppo-dagger-exact's DAgger imitation of the exact solver, on the robot as built: every worker draws a robot from
# the prototype preset's ranges at each reset (sensor bias, noise, drift and latency; cylinder dead time, lag,
# play, start speed and droop; soil; mass), and the policy reads the calibrated attitude estimate in place of the
# sensor's roll and pitch (the bias is not observable from the sensor alone: the estimate measures it against
# the legs' attitude model at rest). The expert reads the same estimate. No terrain preview (exact uses none).
algo: ppo
env_id: WheelLeg-Course-v0
env_kwargs: {terrain_preview: false}
realism: prototype
obs_attitude_source: calibrated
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
