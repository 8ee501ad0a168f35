# What only the simulator knows: the true sensor errors of this run.
odometer_scale_error: 0.055356775101020966  # total k, measured = (1 + k) * true
mount_pitch_deg: -1.1120207626922813
mount_heading_deg: -0.37760500712699807
gyro_bias_turn_on_deg_per_h: [69.11683841295721, 164.32362870023167, 66.08741523667743]
accel_bias_turn_on_m_per_s2: [-0.002606314463208722, 0.0018107117333462355, 0.0008927491447280226]
slips_s: []  # odometer frozen while moving
stationary_s: [[160.0, 190.0], [290.0, 320.0]]
