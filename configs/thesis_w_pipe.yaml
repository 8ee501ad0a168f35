# The reference experiment of the thesis (Chapter 6): a ~30 m test pipe on a roof
# in Ningbo, five 6 m pipes with four joints, W-shaped in plan and profile,
# surveyed with a DuctRunner probe (MEMS IMU + odometer), pulled by hand from A to
# B and back. `graphmap simulate configs/thesis_w_pipe.yaml --out RUN --seed 1`.
# Every key is listed; units are in the key names.
format: graphmap-sim/1          # simulator config version (required)
name: thesis-w-pipe             # run names become <name>-a-to-b and <name>-b-to-a

site:                           # the pipe's entry A = origin of the local ENU frame
  lat_deg: 29.8030475           # WGS84 latitude
  lon_deg: 121.5567167          # WGS84 longitude
  h_m: 35.05                    # ellipsoidal height

pipe:
  initial_heading_deg: 60       # heading of the first pipe, clockwise from north
  initial_pitch_deg: -3         # its slope, positive up
  pieces:                       # consecutive pieces; heading/pitch change smoothly (C2) along each
    - {length_m: 5.7}                                  # pipe 1 (straight)
    - {length_m: 0.6, turn_deg: -30, climb_deg: 6}     # joint 1: a bend over the probe's wheelbase
    - {length_m: 5.4}                                  # pipe 2
    - {length_m: 0.6, turn_deg: 30, climb_deg: -6}     # joint 2
    - {length_m: 5.4}                                  # pipe 3
    - {length_m: 0.6, turn_deg: -30, climb_deg: 6}     # joint 3
    - {length_m: 5.4}                                  # pipe 4
    - {length_m: 0.6, turn_deg: 30, climb_deg: -6}     # joint 4
    - {length_m: 5.7}                                  # pipe 5

timeline:
  still_start_s: 30             # still at the entry before the pull
  still_end_s: 30               # still at the exit after it
  pull_speed_m_per_s: 0.3       # mean speed of the pull
  imu_rate_hz: 100
  odometer_rate_hz: 100
  stops: []                     # intermediate stops, e.g. [{at_fraction: 0.33, duration_s: 20}]: the probe stands
                                # still for duration_s from when the pull has moved for at_fraction (0..1) of its
                                # moving time (pipe length / pull_speed); the speed ramps down before and up after
                                # over 2 s (C2), the pull lasts that much longer; in every pass; written to
                                # run.yaml's stationary_s with the end windows when declare_stationary is true

hand_pull:                      # how a person pulls the rope
  oscillation_amplitude: 0.3    # hand-over-hand speed oscillation, fraction of the mean speed (< 0.8)
  oscillation_hz: 0.5           # its frequency
  jerks_per_minute: 4           # short speed surges (tugs), at random times
  jerk_speed_m_per_s: 0.15      # peak extra speed of a tug
  jerk_width_s: 0.15            # its duration (Gaussian sigma)
  roll_start_sigma_deg: 10      # initial roll of the probe in the pipe, random with this sigma
  roll_drift_deg: 30            # the probe turns about its axis by this much over the pull (sign random)
  roll_wobble_deg: 3            # plus a slow roll wobble of this amplitude (0.05 Hz)
  probe_tilt_deg: 0             # 1-sigma of the probe's axis pitching and yawing against the pipe's within
                                # its play (0: it rides the pipe's axis exactly); configs/curved_400m_field.yaml: 0.2
  probe_tilt_wavelength_m: 5    # the tilt varies along the pipe over wavelengths of 0.5-2x this

return_pass: true               # also simulate the pull back B -> A (probe turned round at B)

imu:                            # the true sensor errors: Microstrain 3DM-GX3-45 class
  gyro_noise_deg_per_s_rthz: 0.03
  gyro_bias_instability_deg_per_h: 18       # sigma of the Gauss-Markov in-run bias
  gyro_turn_on_bias_deg_per_h: 200          # sigma of the constant bias drawn per run
  accel_noise_m_per_s2_rthz: 0.0008
  accel_bias_instability_m_per_s2: 0.0004
  accel_turn_on_bias_m_per_s2: 0.002
  bias_correlation_time_s: 100
  gyro_scale_factor_ppm: 500                # sigma per axis
  accel_scale_factor_ppm: 500
  misalignment_deg: 0.05                    # sigma of each non-orthogonality angle

odometer:
  metres_per_pulse: 0.04313                 # from the manual
  calibrated_scale_error: 0.013             # k in measured = (1 + k) true, from the baseline calibration (Table 6.1); written to run.yaml
  calibration: stated                       # stated: run.yaml states calibrated_scale_error; uncalibrated: run.yaml
                                            # states 0 (a nominal metres_per_pulse) and the true k is +-U(2 %, 4 %)
  scale_error_residual_sigma: 0.02          # the true k differs from the calibration by N(0, sigma): a stale
                                            # calibration, as in the field (tyre wear and pressure, a calibration on
                                            # another pipe or surface, temperature; the thesis's odometer read 1.3 %
                                            # long against its manual value, real car wheels 3.2-3.3 % against
                                            # nominal). 0.002 would be a calibration made on this pipe today
  velocity_noise_m_per_s: 0.021             # wheel jitter while moving (Section 6.2.4)
  mount_pitch_sigma_deg: 1.0                # true mount misalignment of the odometer, drawn per run: field mounts
  mount_heading_sigma_deg: 1.0              # are off by up to ~1-2 deg (a bracket, a wheel on a worn axle)
  lever_arm_b_m: [0.25, 0.05, 0.03]         # IMU -> wheel contact, body FRD
  slips_s: [[96, 102]]                      # the wheel slipped (count froze while moving), A -> B pass
  run_on_m: 0.0                             # the wheel runs on by this distance after each stop and at the exit (0: none)
  run_on_s: 1.0                             # ... counted over this long while the probe is already still

gnss:                           # RTK static occupations of the pipe ends
  lever_arm_b_m: [-0.272, 0.014, 0.043]     # IMU -> surveyed pipe-end point, body FRD
  sigma_enu_m: [0.01, 0.01, 0.02]           # 1-sigma of the fixes (also written to gnss.csv)

output:
  crs: EPSG:32651               # projected CRS for easting/northing outputs (UTM 51N)

marker_spacing_m: 2.0           # rope marks: markers.csv gets the time each mark passed
truth_spacing_m: 0.1            # spacing of truth.csv (the surveyed centreline)
declare_stationary: true        # write the still windows into run.yaml (else estimators detect them)
control_points_every_m: null    # surveyed control points along the pipe every this many metres of chainage
                                # (ends excluded): gnss.csv rows cp1, cp2, ... with the time t the IMU passed
                                # them and the gnss sigma_enu_m; null: entry and exit only
pipe_section_m: 6.0             # the pipes are 6 m lengths: written to run.yaml (joint checkpoints); null if unknown
straight_sections: null         # written to run.yaml when true/false; null: not stated (pipe_section_m above implies straight lengths)
# joint_shocks:                 # optional: jolts at the joints (see configs/straight_joints.yaml); the
#   peak_m_per_s2: 3.0          # thesis gives no figure for them, so the reference experiment has none
#   duration_s: 0.03
#   wheel_offsets_m: [0.5, -0.5]
