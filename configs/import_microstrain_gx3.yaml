# Import spec: a Microstrain 3DM-GX3-35/-45 CSV as written by MIP Monitor:
# a preamble, then one row of column names, then one row per IMU packet:
#   GPS TFlags,GPS Week,GPS TOW,IMU Timestamp [x800E],IMU Sync Flags [x800F],
#   IMU Sync Seconds [x800F],IMU Sync Nanoseconds [x800F],
#   X Accel [x8004],Y Accel [x8004],Z Accel [x8004],
#   X Gyro [x8005],Y Gyro [x8005],Z Gyro [x8005],X Mag [x8006],Y Mag [x8006],Z Mag [x8006]
# Scaled accelerometer in g, gyro in rad/s, sensor frame x forward, y right,
# z down (a still, level unit reads Z Accel = -1 g). Time: GPS TOW [s] of the
# packet. Check how many preamble lines your MIP Monitor version writes and set
# file.skip_lines to that. Keys: configs/import_spec_example.yaml.
format: graphmap-import/1
file:
  delimiter: ","
  skip_lines: 4           # the preamble before the row of column names
  header: true
time:
  column: GPS TOW
  scale_s: 1.0
  origin: first           # t = 0 at the first packet (the TOW itself: origin raw)
  # a log that crosses a GPS week boundary: wrap: 604800
imu:
  gyro:
    unit: rad/s
    axes:
      - {column: "X Gyro [x8005]", points: forward}
      - {column: "Y Gyro [x8005]", points: right}
      - {column: "Z Gyro [x8005]", points: down}
  accel:
    unit: g
    axes:
      - {column: "X Accel [x8004]", points: forward}
      - {column: "Y Accel [x8004]", points: right}
      - {column: "Z Accel [x8004]", points: down}
odometer:
  metres_per_pulse: 0.04313
  counters: []            # e.g. [{column: Odometer, bits: 32}] when the logger appends one
