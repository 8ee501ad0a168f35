# The 400 m curving pass of configs/curved_400m.yaml (same pipe, stops, slips, stale
# calibration) under field conditions (issue 21): the roll drifts 45 deg with a 3 deg
# wobble, a hand pull with surges, the wheel runs on at each stop, and datasheet-grade
# turn-on errors of a Microstrain 3DM-GX3-45 class IMU. Where each number comes from is
# written next to it ("Table 4.2" = thesis seed/thesis.txt Table 4.2, which quotes the
# 3DM-GX3-45 datasheet, Microstrain 2014). The datasheet gives in-run stabilities, not
# turn-on (run-to-run) values; those are the issue's figures for the class.
# `graphmap simulate configs/curved_400m_field.yaml --out RUN --seed 1`.
# Every key is listed; units are in the key names (each explained in configs/thesis_w_pipe.yaml).
format: graphmap-sim/1          # simulator config version (required)
name: curved-400m-field        # run names become <name>-a-to-b and <name>-b-to-a

site:                           # the pipe's entry A = origin of the local ENU frame
  lat_deg: 52.0                 # WGS84 latitude (the Netherlands: a mid-latitude Earth rate and gravity)
  lon_deg: 5.0                  # WGS84 longitude
  h_m: 45.0                     # ellipsoidal height

pipe:
  initial_heading_deg: 110      # heading of the first piece, clockwise from north
  initial_pitch_deg: 0          # its slope, positive up
  pieces:                       # 16 x 25 m = 400 m; each piece turns and climbs with a C2 profile, so the
                                # tightest radius is 25 m / (1.875 x turn): 75 m at the 10 deg pieces
    - {length_m: 25.0, turn_deg: 6, climb_deg: -1.5}
    - {length_m: 25.0, turn_deg: 9, climb_deg: 1}
    - {length_m: 25.0, turn_deg: 7, climb_deg: 2}
    - {length_m: 25.0, turn_deg: -5, climb_deg: 1}
    - {length_m: 25.0, turn_deg: -10, climb_deg: -1.5}
    - {length_m: 25.0, turn_deg: -8, climb_deg: -2}
    - {length_m: 25.0, turn_deg: -6, climb_deg: -1}
    - {length_m: 25.0, turn_deg: 5, climb_deg: 1}
    - {length_m: 25.0, turn_deg: 10, climb_deg: 2}
    - {length_m: 25.0, turn_deg: 8, climb_deg: 1}
    - {length_m: 25.0, turn_deg: 6, climb_deg: -1}
    - {length_m: 25.0, turn_deg: -7, climb_deg: -2}
    - {length_m: 25.0, turn_deg: -10, climb_deg: -1.5}
    - {length_m: 25.0, turn_deg: -9, climb_deg: 1}
    - {length_m: 25.0, turn_deg: 5, climb_deg: 1.5}
    - {length_m: 25.0, turn_deg: 8, climb_deg: 0}

timeline:
  still_start_s: 30             # still at the entry before the pull
  still_end_s: 30               # still at the exit after it
  pull_speed_m_per_s: 0.3       # mean speed of the pull while moving (1333 s of moving; the stops add 45 s)
  imu_rate_hz: 100
  odometer_rate_hz: 100
  stops:                        # intermediate stops: the probe stands still for duration_s from when the pull
                                # has moved for at_fraction (0..1) of its moving time (pipe length / pull_speed);
                                # the speed ramps down before and up after over 2 s (C2), the pull lasts that much
                                # longer; in every pass. Here, on the run clock: still 470.0-490.0 s and
                                # 943.3-968.3 s; the pull ends at 1408.3 s, the run at 1438.3 s
    - {at_fraction: 0.33, duration_s: 20}   # at ~1/3 (chainage ~132 m)
    - {at_fraction: 0.67, duration_s: 25}   # at ~2/3 (chainage ~268 m)

hand_pull:                      # how a person pulls the rope
  oscillation_amplitude: 0.3    # hand-over-hand speed oscillation, fraction of the mean speed (< 0.8)
  oscillation_hz: 0.5           # its frequency
  jerks_per_minute: 4           # short speed surges (tugs), at random moving times
  jerk_speed_m_per_s: 0.15      # peak extra speed of a tug
  jerk_width_s: 0.15            # its duration (Gaussian sigma)
  roll_start_sigma_deg: 10      # initial roll of the probe in the pipe, random with this sigma
  roll_drift_deg: 45            # the probe turns about its axis by this much over the pull (sign random; not while stopped)
  roll_wobble_deg: 3            # plus a slow roll wobble of this amplitude (0.05 Hz; not while stopped)
  probe_tilt_deg: 0.2           # the probe's axis pitches and yaws against the pipe's within its play, 1-sigma
                                # (assumed: ~2 mm of play over a ~0.6 m wheelbase; not measured), so the
                                # probe moves slightly sideways in its own frame (v x tilt, ~1 mm/s here)
  probe_tilt_wavelength_m: 3    # ... varying along the pipe over wavelengths of 1.5-6 m

return_pass: false              # one pass A -> B only

imu:                            # the true sensor errors: Microstrain 3DM-GX3-45 class, field grade
  gyro_noise_deg_per_s_rthz: 0.03           # Table 4.2: noise 0.03 deg/s/sqrt(Hz)
  gyro_bias_instability_deg_per_h: 18       # Table 4.2: in-run bias stability 18 deg/h (Gauss-Markov sigma)
  gyro_turn_on_bias_deg_per_h: 180          # 0.05 deg/s run-to-run (issue 21; not in Table 4.2)
  accel_noise_m_per_s2_rthz: 0.0008         # Table 4.2: noise 0.0008 m/s^2/sqrt(Hz)
  accel_bias_instability_m_per_s2: 0.0004   # Table 4.2: in-run bias stability 0.04 mg
  accel_turn_on_bias_m_per_s2: 0.04         # ~4 mg sigma: the 3-5 mg turn-on of the class (issue 21; not in
                                            # Table 4.2), 20 x the thesis config's good unit (0.002)
  bias_correlation_time_s: 100              # thesis EKF tuning (Chapter 6)
  gyro_scale_factor_ppm: 2000               # 0.2 % (issue 21: an uncalibrated unit; Table 4.2 gives only the
                                            # scale-factor stability, +-0.05 %)
  accel_scale_factor_ppm: 1000              # 0.1 % (issue 21; Table 4.2 stability +-0.05 %)
  misalignment_deg: 0.05                    # Table 4.2: alignment error +-0.05 deg (gyros and accelerometers)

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
  slips_s: [[250, 253], [700, 704], [1150, 1156]]  # the wheel slipped (count froze while moving), run clock:
                                            # 3 s, 4 s and 6 s, each while moving (clear of the stops and their ramps)
  run_on_m: 0.05                            # the wheel runs on by 5 cm at each stop (the two stops and the exit;
                                            # not the entry) while the probe and the IMU are still: a few cm
                                            # (issue 21). 0: no run-on (the default)
  run_on_s: 1.0                             # ... counted at a constant rate over this long after the probe stopped

gnss:                           # RTK static occupations of the pipe ends
  lever_arm_b_m: [-0.272, 0.014, 0.043]     # IMU -> surveyed pipe-end point, body FRD
  sigma_enu_m: [0.01, 0.01, 0.02]           # 1-sigma of the fixes (also written to gnss.csv)

output:
  crs: EPSG:32631               # projected CRS for easting/northing outputs (UTM 31N)

marker_spacing_m: 2.0           # rope marks: markers.csv gets the time each mark passed
truth_spacing_m: 0.1            # spacing of truth.csv (the surveyed centreline)
declare_stationary: false       # run.yaml gets no stationary_s: the estimators detect the still windows (ends and stops)
control_points_every_m: null    # e.g. 200: gnss.csv control points (with t) every 200 m; see thesis_w_pipe.yaml
pipe_section_m: null            # no straight lengths in a bore: unknown (null)
straight_sections: false        # a bore curves everywhere: no straightness assumed (true would hold its zero-curvature stretches straight)
