pump:
  speed_rpm: 5000.0
  outlet_pressure_mpa: 16.0
  inlet_pressure_mpa: 0.28
  plungers: 9
  plunger_diameter_mm: 6.0
  distribution_radius_mm: 10.3
  swash_angle_deg: 15.0
  volumetric_efficiency: 1.0
  hydromechanical_efficiency: 1.0
faults:
  S1:
    name: shaft displacement
    change:
      d_swash_angle_deg: -2.0
      d_outlet_pressure_mpa: 0.0
      d_plungers: 0.0
      d_stroke: 0.0
  S2:
    name: pipeline leakage
    change:
      d_swash_angle_deg: 0.0
      d_outlet_pressure_mpa: -2.0
      d_plungers: 0.0
      d_stroke: 0.0
  S3:
    name: piston sticking
    change:
      d_swash_angle_deg: 0.0
      d_outlet_pressure_mpa: 0.0
      d_plungers: -1.0
      d_stroke: 0.0
  S4:
    name: spring breakage
    change:
      d_swash_angle_deg: 0.0
      d_outlet_pressure_mpa: 0.0
      d_plungers: 0.0
      d_stroke: -0.02
schedule:
  normal_steps: 100
  ramp_steps: 200
  fault_steps: 100
  profile:
    kind: linear
noise:
  relative_sigma: 0.01
filter:
  ukf_alpha: 1.0
  ukf_beta: 2.0
  ukf_kappa: 0.0
  process_noise_relative:
  - 0.001
  - 0.001
  - 0.001
  measurement_noise_relative:
  - 0.05
  - 0.05
  - 0.05
  - 0.05
  - 0.05
  initial_covariance_relative:
  - 0.01
  - 0.01
  - 0.01
svm:
  C: 10.0
  gamma: scale
  train_steps_per_state: 400
  settle_steps: 20
  calibration_folds: 5
  residual_window: 1
diagnosis:
  alpha_p:
  - 0.98
  - 0.95
  threshold: 0.95
  floor: 0.01
  feedback: true
  stuck_steps: 10
  alarm:
    confirm_steps: 1
    window_steps: null
    clear_steps: 1
  methods:
  - MM
  - SVM
  - SVM-MM
  verdict_method: null
  target_arl0: 1000.0
  detectors:
    chi2:
      threshold: null
      window: 5
    cusum:
      threshold: null
      drift: 0.5
    glr_mean:
      threshold: null
      window: 100
    glr_ramp:
      threshold: null
      window: 100
monte_carlo:
  seeds: 20
  base_seed: 20221968
sweep:
  start: 0.9
  stop: 1.0
  step: 0.005
  seeds: 200
  chunk_seeds: 250
compare:
  methods:
  - MM
  - SVM
  - SVM-MM
  - IMM
  - log-linear
  - chi2
  - CUSUM
  - GLR-mean
  - GLR-ramp
  seeds: 200
  chunk_seeds: 250
  healthy_chunk_seeds: 500
  healthy_steps: 20000
  block_steps: 500
  probability_thresholds:
    MM:
    - 0.5
    - 0.9
    - 0.95
    - 0.955
    - 0.957
    - 0.958
    - 0.9585
    - 0.959
    - 0.9593
    - 0.9596
    - 0.9598
    - 0.9599
    SVM:
    - 0.0001
    - 0.0003
    - 0.001
    - 0.003
    - 0.01
    - 0.015
    - 0.02
    - 0.03
    - 0.05
    - 0.1
    - 0.3
    - 0.5
    - 0.8
    - 0.95
    SVM-MM:
    - 0.5
    - 0.8
    - 0.85
    - 0.88
    - 0.9
    - 0.905
    - 0.91
    - 0.915
    - 0.92
    - 0.93
    - 0.935
    - 0.94
    - 0.945
    - 0.95
    - 0.955
    IMM:
    - 0.99
    - 0.995
    - 0.998
    - 0.9985
    - 0.9988
    - 0.999
    - 0.9991
    - 0.9992
    - 0.9993
    - 0.9994
    - 0.9995
    log-linear:
    - 0.9
    - 0.94
    - 0.95
    - 0.953
    - 0.955
    - 0.956
    - 0.957
    - 0.958
    - 0.959
    - 0.96
    - 0.962
    - 0.965
  switch_probability: 0.001
  imm_floor: 0.0
  chi2_window: 5
  chi2_levels:
  - 1.0e-08
  - 1.0e-07
  - 1.0e-06
  - 1.0e-05
  - 0.0001
  - 0.001
  - 0.01
  cusum_drift: 0.5
  cusum_thresholds:
  - 2.0
  - 4.0
  - 6.0
  - 8.0
  - 10.0
  - 13.0
  - 16.0
  - 20.0
  glr_window: 100
  glr_thresholds:
  - 10.0
  - 14.0
  - 18.0
  - 22.0
  - 26.0
  - 30.0
  - 36.0
  - 44.0
  innovation_scale: auto
  isolation_alpha: 1.0
  arl0_targets:
  - 1000.0
  - 10000.0
  report_seeds: 50
  report_healthy_steps: 2000
scenarios:
  single:
  - S1
  - S2
  - S3
  - S4
  pairs:
  - - S1
    - S2
  - - S3
    - S4
  unknown:
    U1:
      d_swash_angle_deg: 2.0
      d_outlet_pressure_mpa: 0.0
      d_plungers: 0.0
      d_stroke: 0.0
prognosis:
  write: true
  limit:
    severity: 1.0
  rate_change:
  - 0.1
  - 4.0
  manoeuvre: acceleration
  switch_probability: 0.005
  manoeuvre_steps: 7.0
  state_noise: 0.1
  interval: 0.9
  alpha: 0.2
  lam: 0.5
  models:
  - linear
  model_switch: 0.0001
  walk_cv: 1.0
  growth_offset: 0.05
  model_uncertainty: null
  from_detection: false
  candidate_weights: severity
  confirm_weight: 0.1
plant:
  pump:
    speed_rpm: null
    outlet_pressure_mpa: null
    inlet_pressure_mpa: null
    plungers: null
    plunger_diameter_mm: null
    distribution_radius_mm: null
    swash_angle_deg: null
    volumetric_efficiency: null
    hydromechanical_efficiency: null
  relative_sigma: null
  bias_relative:
  - 0.0
  - 0.0
  - 0.0
  - 0.0
  - 0.0
  profile:
    speed_steps: []
    load_steps: []
    speed_wander: 0.0
    load_wander: 0.0
    wander_steps: 200.0
calibration:
  noise_inflation: 5.0
  min_steps: 200
  max_gain_change: 0.01
  svm_sigma: 0.01
  healthy_steps: 600
  carry_uncertainty: noise
input_units: {}
