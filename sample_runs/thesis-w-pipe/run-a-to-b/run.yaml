format: graphmap-run/1
name: "thesis-w-pipe-a-to-b"
imu:
  axes: FRD  # imu.csv axes; R_body_from_sensor (body = FRD)
  gyro_noise_deg_per_s_rthz: 0.03
  gyro_bias_instability_deg_per_h: 18.0
  accel_noise_m_per_s2_rthz: 0.0008
  accel_bias_instability_m_per_s2: 0.0004
  bias_correlation_time_s: 100.0
odometer:
  metres_per_pulse: 0.04313
  velocity_noise_m_per_s: 0.021
  scale_error: 0.013  # measured = (1 + k) * true
  lever_arm_b_m: [0.25, 0.05, 0.03]  # IMU -> wheel contact, body FRD
gnss:
  lever_arm_b_m: [-0.272, 0.014, 0.043]  # IMU -> point gnss.csv positions
output:
  crs: "EPSG:32651"
site:
  origin_lat_deg: 29.8030475
  origin_lon_deg: 121.5567167
  origin_h_m: 35.05
stationary_s: [[0.0, 30.0], [130.0, 160.0]]
pipe_section_m: 6.0
