# The paper's scenario (Yu et al. 2022, Section 4; SPEC.md). These are also the built-in
# defaults: every pumpdiag command runs with them when no --config is given.

pump:                       # Table 1 operating point; geometry consistent with it (SPEC §1)
  speed_rpm: 5000.0
  outlet_pressure_mpa: 16.0
  inlet_pressure_mpa: 0.28  # Table 1 gives 0.25–0.3
  plungers: 9
  plunger_diameter_mm: 6.0
  distribution_radius_mm: 10.3
  swash_angle_deg: 15.0
  volumetric_efficiency: 1.0        # q = η_v × geometric flow (1: the paper's lossless pump)
  hydromechanical_efficiency: 1.0   # M = geometric torque / η_hm (1: the paper)

faults:                     # Table 2; each change is added to the nominal value
  S1: {name: shaft displacement, change: {d_swash_angle_deg: -2.0}}
  S2: {name: pipeline leakage, change: {d_outlet_pressure_mpa: -2.0}}
  S3: {name: piston sticking, change: {d_plungers: -1.0}}
  S4: {name: spring breakage, change: {d_stroke: -0.02}}   # added to tan γ, as Eq. 21 writes it

schedule:                   # 100 normal, 200 linear ramp, 100 full fault (400 steps)
  normal_steps: 100
  ramp_steps: 200
  fault_steps: 100
  profile: {kind: linear}   # how s grows over the ramp: linear (the paper); exponential {rate: 3.0};
                            # step {at: 0.5, height: 1.0}; random_walk {shape: 1.0} (gamma increments)

noise:
  relative_sigma: 0.01      # "1 % Gaussian noise" on every channel; or five: [N, M, p_i, p_o, q]

filter:                     # every state model's UKF (SPEC §3)
  ukf_alpha: 1.0
  ukf_beta: 2.0
  ukf_kappa: 0.0
  process_noise_relative: [0.001, 0.001, 0.001]         # σ of w_k / nominal (N, M, p_i)
  measurement_noise_relative: [0.05, 0.05, 0.05, 0.05, 0.05]  # the filter's R: 5 %, not the data's 1 %
  initial_covariance_relative: [0.01, 0.01, 0.01]

svm:                        # RBF SVC + per-class Platt sigmoids (Eq. 11)
  C: 10.0
  gamma: scale
  train_steps_per_state: 400
  settle_steps: 20
  calibration_folds: 5
  residual_window: 1        # the SVM classifies the mean of the last L residuals (1: the paper)

diagnosis:
  alpha_p: [0.98, 0.95]     # SVM-MM1 and SVM-MM2 of Table 3
  threshold: 0.95           # Eq. 13
  floor: 0.01               # min p^MM (Section 2.2)
  feedback: true            # the fused vector is the next step's prior
  alarm:                    # alarm logic beyond the paper; all 1 = off (the paper's Eq. 13 state)
    confirm_steps: 1        # a new fault/"unknown" is held once seen on k of the last n steps
    window_steps: null      # n (null = confirm_steps: k steps in a row)
    clear_steps: 1          # back to normal after this many normal steps in a row (hysteresis)

monte_carlo:
  seeds: 20                 # noise seeds for diagnose / reproduce
  base_seed: 20221968

sweep:                      # sweep-alpha's default grid: 0.90, 0.905, …, 1.00 (21 values)
  start: 0.90
  stop: 1.00
  step: 0.005
  seeds: 200
  chunk_seeds: 250

compare:                    # `pumpdiag compare`: methods at matched false alarms (README, "Comparing methods")
  methods: [MM, SVM, SVM-MM, IMM, log-linear, chi2, CUSUM, GLR-mean, GLR-ramp]  # SVM-MM, log-linear at each diagnosis.alpha_p
  seeds: 200                # seeds per fault and healthy runs (--seeds)
  chunk_seeds: 250          # seeds per chunk of a fault
  healthy_chunk_seeds: 500  # seeds per chunk of healthy runs
  healthy_steps: 20000      # healthy steps per seed (ARL₀)
  block_steps: 500          # healthy runs are streamed in blocks of this many steps
  probability_thresholds:   # per probability method: alarm when p_S0 falls below a value of its grid
    MM: [0.5, 0.9, 0.95, 0.955, 0.957, 0.958, 0.9585, 0.959, 0.9593, 0.9596, 0.9598, 0.9599]  # p_S0 ≤ 0.96 with the floor
    SVM: [0.0001, 0.0003, 0.001, 0.003, 0.01, 0.015, 0.02, 0.03, 0.05, 0.1, 0.3, 0.5, 0.8, 0.95]
    SVM-MM: [0.5, 0.8, 0.85, 0.88, 0.9, 0.905, 0.91, 0.915, 0.92, 0.93, 0.935, 0.94, 0.945, 0.95, 0.955]
    IMM: [0.99, 0.995, 0.998, 0.9985, 0.9988, 0.999, 0.9991, 0.9992, 0.9993, 0.9994, 0.9995]  # p_S0 near 1 − s
    log-linear: [0.9, 0.94, 0.95, 0.953, 0.955, 0.956, 0.957, 0.958, 0.959, 0.96, 0.962, 0.965]
  switch_probability: 0.001 # IMM: Markov switching probability s (prior Πᵀp, no floor)
  imm_floor: 0.0            # IMM: floor (0 = none)
  chi2_window: 5            # χ² test: window w of the summed NIS (χ²_{5w})
  chi2_levels: [1.0e-08, 1.0e-07, 1.0e-06, 1.0e-05, 0.0001, 0.001, 0.01]  # nominal per-step false-alarm levels
  cusum_drift: 0.5          # CUSUM: drift ν of the 10 one-sided charts
  cusum_thresholds: [2.0, 4.0, 6.0, 8.0, 10.0, 13.0, 16.0, 20.0]
  glr_window: 100           # GLR: largest change age (a geometric grid of ages up to it)
  glr_thresholds: [10.0, 14.0, 18.0, 22.0, 26.0, 30.0, 36.0, 44.0]
  innovation_scale: auto    # detectors' innovations × σ_R/σ_data (auto) or a number
  isolation_alpha: 1.0      # the detectors isolate with SVM-MM at this α_p (1 = the MM)
  arl0_targets: [1000.0, 10000.0]  # matched ARL₀ of "Which method wins"
  report_seeds: 50          # reproduce's small comparison for REPORT.md: seeds …
  report_healthy_steps: 2000  # … and healthy steps per seed

scenarios:
  single: [S1, S2, S3, S4]
  pairs: [[S1, S2], [S3, S4]]         # Section 4.2, Table 4
  unknown:                            # faults outside the catalogue
    U1: {d_swash_angle_deg: 2.0}      # the swash plate tilting the other way

prognosis:                  # beyond the paper: severity s of the isolated fault, its rate, the RUL
  write: true               # diagnose writes severity.csv, prognosis.csv/.md and severity figures
  limit: {severity: 1.0}    # end of life: s = 1, or e.g. {channel: q, relative_change: -0.10}
                            # or {channel: p_o, absolute_change: -2.0} (MPa), at the operating point
  rate_change: [0.1, 4.0]   # IMM of constant-velocity models: ṡ may drift by c × 1/T over one ramp
                            # length; first the quiet model, then the manoeuvre model(s); one value = one filter
  manoeuvre: acceleration    # a manoeuvre model's noise: acceleration (as the quiet one's, own c) or
                            # rate_jump (ṡ alone jumps by c/T per step: sharper kinks, noisier rate)
  switch_probability: 0.005 # IMM: P(quiet → manoeuvre) per step
  manoeuvre_steps: 7.0      # IMM: mean steps in a manoeuvre model before returning to the quiet one
  state_noise: 0.1          # × the diagnosis filters' Q on (N, M, p_i) in the severity filter
  interval: 0.90            # central interval of ŝ, ṡ and the RUL
  alpha: 0.2                # α of the prognostic horizon and α–λ accuracy (Saxena et al. 2008)
  lam: 0.5                  # λ of α–λ accuracy

plant:                      # the pump that makes simulated data (SPEC §10); empty = the model
  pump:                     # any pump: field (incl. efficiencies); null = the model's value
    speed_rpm: null
    outlet_pressure_mpa: null
    inlet_pressure_mpa: null
    plungers: null
    plunger_diameter_mm: null
    distribution_radius_mm: null
    swash_angle_deg: null
    volumetric_efficiency: null
    hydromechanical_efficiency: null
  relative_sigma: null      # the data's noise, one σ or five; null = noise.relative_sigma
  bias_relative: [0.0, 0.0, 0.0, 0.0, 0.0]   # additive sensor bias / operating value (N, M, p_i, p_o, q)
  profile:
    speed_steps: []         # [[step, relative change], …]: speed × (1 + change) from that step on
    load_steps: []          # the same for the load (outlet pressure; the torque follows)
    speed_wander: 0.0       # σ of a slow AR(1) wander of the speed, relative
    load_wander: 0.0        # the same for the load
    wander_steps: 200.0     # the wander's correlation time in steps

calibration:                # pumpdiag calibrate and sweep --calibrate (SPEC §10)
  noise_inflation: 5.0      # the filters' R = 5 × the data's σ̂ (the paper config's 5 % over 1 %)
  min_steps: 200            # fewest complete healthy steps
  max_gain_change: 0.01     # q/N or (p_o − p_i)/M moving by more than 1 % is not healthy
  svm_sigma: 0.01           # svm.residual_window = (max σ̂ / this)², rounded, at least 1
  healthy_steps: 600        # the healthy run sweep --calibrate calibrates each plant on

input_units: {}             # units of measurement-file channels, e.g. {p_o: bar, q: m3/s}; --units wins
