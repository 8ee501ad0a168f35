# Import spec: an Xsens MT Manager export (File > Export, comma-separated), e.g.
#   // General information:
#   //  MT Manager version: 2022.2.0
#   // Device information:
#   //  DeviceId: 00B42D4F
#   ...
#   // Coordinate system: ENU
#   PacketCounter,SampleTimeFine,Acc_X,Acc_Y,Acc_Z,Gyr_X,Gyr_Y,Gyr_Z
#   51400,1543289076,0.069663,-0.012828,9.978389,0.001960,-0.000371,0.005926
# Acc_* are m/s^2, Gyr_* rad/s, in the sensor frame: x forward, y left, z up as
# the MTi sits in the probe. SampleTimeFine counts 10 kHz ticks (1e-4 s) and wraps:
# at 2**32 on the MTi 1- and 600-series, at 864000000 (one day) on the MTi 10-
# and 100-series -- set time.wrap to match the device.
# A tab-separated .txt export: change file.delimiter to tab.
# MT Manager cannot log a wheel odometer; if the logging PC appends the counter as
# a column (here: "Odometer"), list it under odometer.counters, else leave the list
# empty and no odometer.csv is written. Keys: configs/import_spec_example.yaml.
format: graphmap-import/1
file:
  delimiter: ","
  comment: "//"           # the export's information block
  header: true            # PacketCounter,SampleTimeFine,...
time:
  column: SampleTimeFine
  scale_s: 1.0e-4         # 10 kHz ticks
  wrap: 4294967296        # 2**32 (MTi 1/600-series); 864000000 for MTi 10/100-series
  origin: first           # t = 0 at the first sample
imu:
  gyro:
    unit: rad/s
    axes:
      - {column: Gyr_X, points: forward}
      - {column: Gyr_Y, points: left}
      - {column: Gyr_Z, points: up}
  accel:
    unit: m/s^2
    axes:
      - {column: Acc_X, points: forward}
      - {column: Acc_Y, points: left}
      - {column: Acc_Z, points: up}
odometer:
  metres_per_pulse: 0.04313
  counters: []            # e.g. [{column: Odometer, bits: 16}] when the counter is in the export
run:
  imu:                    # Xsens MTi-G (thesis Ch. 6)
    gyro_noise_deg_per_s_rthz: 0.05
    gyro_bias_instability_deg_per_h: 20
    accel_noise_m_per_s2_rthz: 0.002
    accel_bias_instability_m_per_s2: 0.02
