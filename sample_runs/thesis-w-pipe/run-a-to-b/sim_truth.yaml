# What only the simulator knows: the true sensor errors of this run.
odometer_scale_error: 0.017235677510102097  # total k, measured = (1 + k) * true
mount_pitch_deg: -0.5560103813461407
mount_heading_deg: -0.18880250356349904
gyro_bias_turn_on_deg_per_h: [69.11683841295721, 164.32362870023167, 66.08741523667743]
accel_bias_turn_on_m_per_s2: [-0.002606314463208722, 0.0018107117333462355, 0.0008927491447280226]
slips_s: [[96.0, 102.0]]  # odometer frozen while moving
stationary_s: [[0.0, 30.0], [130.0, 160.0]]
