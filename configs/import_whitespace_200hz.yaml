# Import spec: a 200 Hz whitespace-separated probe log with no header and no time
# column. Seven fields a line:
#   odometer-count  accZ(down)  accY(right)  accX(backward)  gyroZ(down)  gyroX(backward)  gyroY(right)
# accelerometer in m/s^2, gyro in deg/s; the odometer is a 16-bit pulse counter
# that wraps at 65536. Every key is explained in configs/import_spec_example.yaml.
#   graphmap import log probe.txt --spec configs/import_whitespace_200hz.yaml --out runs/probe
format: graphmap-import/1
file:
  delimiter: whitespace
  skip_lines: 0
  header: false
  columns: 7
time:
  rate_hz: 200            # no time column: t = i / 200 s
imu:
  gyro:
    unit: deg/s
    axes:
      - {column: 6, points: backward}   # gyroX(backward)
      - {column: 7, points: right}      # gyroY(right)
      - {column: 5, points: down}       # gyroZ(down)
  accel:
    unit: m/s^2
    axes:
      - {column: 4, points: backward}   # accX(backward)
      - {column: 3, points: right}      # accY(right)
      - {column: 2, points: down}       # accZ(down)
odometer:
  metres_per_pulse: 0.04313
  counters:
    - {column: 1, bits: 16}             # unsigned 16-bit, wraps at 65536
