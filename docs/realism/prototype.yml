realism: 1
name: prototype
randomize: true
parameters:
  cylinder_delay_s:
    value: 0.02
    low: 0.0
    high: 0.04
    unit: s
    source: 'estimate, to be identified: the stepper driver''s and the bus''s command
      latency'
  cylinder_lag_s:
    value: 0.03
    low: 0.0
    high: 0.06
    unit: s
    source: 'estimate, to be identified: the stepper driver''s acceleration ramp'
  cylinder_backlash_m:
    value: 0.0003
    low: 0.0
    high: 0.0006
    unit: m
    source: 'datasheet class: ball-screw cylinders 0.05-0.3 mm, plus the clevis pins;
      estimate, to be identified'
  cylinder_deadband_m_s:
    value: 0.0005
    low: 0.0
    high: 0.001
    unit: m/s
    source: 'estimate, to be identified: the stepper''s start speed'
  cylinder_quantum_m:
    value: 1.25e-05
    low: 1.25e-05
    high: 1.25e-05
    unit: m
    source: 'datasheet class: 5 mm screw lead, 200 steps per revolution, half steps'
  cylinder_droop_ratio:
    value: 0.3
    low: 0.1
    high: 0.5
    unit: '1'
    source: 'datasheet class: a stepper''s torque falls with speed; estimate, to be
      identified'
  cylinder_friction_n:
    value: 100.0
    low: 0.0
    high: 200.0
    unit: N
    source: 'estimate, to be identified: screw and seal friction'
  imu_bias_rad:
    value: 0.029670597283903602
    low: 0.0
    high: 0.029670597283903602
    unit: rad
    source: 'paper: Table 3''s final errors (-1.3 to 1.5 deg) are what a levelling
      controller leaves of a sensor bias it cannot see; fitted to their means by `wheelleg
      prototype-fit --fit` (each axis uniform in +-1.7 deg; docs/realism/prototype-fit.md)'
  imu_noise_rad:
    value: 0.0017453292519943296
    low: 0.0008726646259971648
    high: 0.003490658503988659
    unit: rad
    source: 'datasheet class: MEMS attitude sensor, 0.1 deg'
  imu_drift_rad:
    value: 0.0008726646259971648
    low: 0.0
    high: 0.0017453292519943296
    unit: rad
    source: datasheet class; estimate, to be identified
  imu_drift_tau_s:
    value: 10.0
    low: 5.0
    high: 30.0
    unit: s
    source: datasheet class; estimate, to be identified
  gyro_noise_rad_s:
    value: 0.008726646259971648
    low: 0.003490658503988659
    high: 0.017453292519943295
    unit: rad/s
    source: datasheet class
  sensor_latency_s:
    value: 0.02
    low: 0.0
    high: 0.04
    unit: s
    source: 'estimate, to be identified: one control period of the bus'
  length_noise_m:
    value: 0.0005
    low: 0.0002
    high: 0.001
    unit: m
    source: 'datasheet class: the cylinders'' position feedback'
  force_noise_n:
    value: 20.0
    low: 10.0
    high: 40.0
    unit: N
    source: 'datasheet class: wheel load cells'
  soil_sinkage_m:
    value: 0.005
    low: 0.002
    high: 0.01
    unit: m
    source: 'the tyres'' deflection on the firm ground of the paper''s in-situ trials,
      2-10 mm (field soil sinks a loaded wheel 5-40 mm: a preset file''s range); estimate,
      to be identified'
  soil_damping_ratio:
    value: 1.0
    low: 0.5
    high: 2.0
    unit: '1'
    source: estimate, to be identified
  tyre_friction_ratio:
    value: 0.8
    low: 0.6
    high: 1.1
    unit: '1'
    source: tyre on soil, the domain randomisation's range
  rolling_resistance_ratio:
    value: 0.05
    low: 0.02
    high: 0.1
    unit: '1'
    source: tyre on soil, the literature's 0.02-0.1
  mass_scale_ratio:
    value: 1.0
    low: 0.85
    high: 1.15
    unit: '1'
    source: load from empty to overloaded (the paper's 356 kg nominal)
  com_offset_m:
    value: 0.0
    low: 0.0
    high: 0.08
    unit: m
    source: load placement on the deck
