# import spec — how `graphmap import log` reads one vendor's delimited text log.
#
#   graphmap import log INPUT --spec SPEC.yaml --out RUN_DIR
#
# writes RUN_DIR/imu.csv (t, wx wy wz [rad/s], fx fy fz [m/s^2], FRD body axes:
# x forward along the pipe, y right, z down), RUN_DIR/odometer.csv (t, count
# [, count2]: cumulative pulses, unwrapped), a RUN_DIR/run.yaml skeleton and
# RUN_DIR/import.yaml (provenance). GNSS fixes are added afterwards with
# `graphmap import rtklib-pos` / `graphmap import nmea` (see README.md ("Importing real survey logs")).
#
# Rules: unknown keys are an error; optional keys take the default written next to
# them; every error names the file (this spec or the log) and the line. Columns
# are referred to by their 1-based position (1 = the first field, as in a
# spreadsheet or awk) or, when file.header is true, by their header name.
#
# This example describes a 200 Hz whitespace log without a header or time column:
#   odometer-count accZ(down) accY(right) accX(backward) gyroZ(down) gyroX(backward) gyroY(right)
# (the same as configs/import_whitespace_200hz.yaml, plus every optional key).

# Optional. The spec format and version; if given, exactly this string.
format: graphmap-import/1

# Optional. The run's name in run.yaml. Default: the input file's name without suffix.
name: probe-pull-a-to-b

# REQUIRED. The text layout of the log.
file:
  # REQUIRED. How fields are separated: whitespace (any run of spaces/tabs),
  # "," (or comma), tab (or "\t"), ";" (or semicolon), "|".
  delimiter: whitespace
  # Lines skipped unconditionally at the top (a vendor preamble), >= 0. Default 0.
  skip_lines: 0
  # Optional. After the skipped lines, lines starting with this text are ignored
  # (Xsens MT Manager: "//"). Blank lines are always ignored. Default: none.
  comment: "#"
  # Whether the first non-ignored line is a row of column names. Default false.
  header: false
  # Number of fields on every data line, >= 1. REQUIRED without a header; with a
  # header it defaults to the header's count (and must match it if given).
  # A line with another count is an error naming that line.
  columns: 7

# REQUIRED. Where the time of each row comes from: exactly one of `column` or `rate_hz`.
time:
  # A time column (1-based number or header name). Times must increase strictly.
  # column: 1
  # Seconds per unit of the time column, > 0. Default 1 (seconds). Xsens
  # SampleTimeFine: 1.0e-4 (10 kHz ticks). Only with `column`.
  # scale_s: 1.0
  # Optional. The raw time column wraps modulo this value (in its own units), e.g.
  # 4294967296 for a 32-bit tick counter, 604800 for GPS time of week. A step is
  # (raw_k - raw_k-1) mod wrap and must lie in (0, wrap/2); anything else is time
  # going backwards. Only with `column`. Default: no wrap.
  # wrap: 4294967296
  # first: t = 0 at the first row; raw: t = raw * scale_s (keeps e.g. GPS time of
  # week). Only with `column`. Default first.
  # origin: first
  # A fixed sample rate [Hz], > 0, when the log has no time column: t = start_s + i / rate_hz.
  rate_hz: 200
  # Time of the first row with rate_hz [s]. Default 0. Only with rate_hz.
  start_s: 0.0
  # Optional. Ties the log clock to GNSS time: the date and time at which log
  # t = 0, in GPST or UTC ("yyyy/mm/dd hh:mm:ss[.sss]" or ISO "yyyy-mm-ddThh:mm:ss").
  # With it, `graphmap import rtklib-pos/nmea` writes each occupation's middle as
  # its gnss.csv `t` on the log clock; without it, entry/exit rows have no `t`
  # and are tied to the first/last still period.
  gnss_tie:
    log_zero: "2026/03/14 02:13:00.000"
    # GPST or UTC (GPS - UTC leap seconds are applied: 18 s since 2017). Default GPST.
    scale: GPST

# REQUIRED. The IMU columns. Each sensor lists its three columns, in any order;
# `points` says which way that sensor axis points in the probe: forward,
# backward, right, left, down or up. The reading is the component along that
# direction, so "points: backward" is negated into body x. The three must cover
# forward/backward, right/left and down/up once each (axes parallel to the probe's;
# a tilted mount is not supported).
imu:
  gyro:
    # REQUIRED. rad/s, deg/s, deg/h (angular rates) or rad, deg (angle increments
    # per row: divided by the row's interval t_k - t_k-1; the first row by the
    # median interval).
    unit: deg/s
    axes:
      - {column: 6, points: backward}   # gyroX(backward)
      - {column: 7, points: right}      # gyroY(right)
      - {column: 5, points: down}       # gyroZ(down)
  accel:
    # REQUIRED. m/s^2 (also m/s2), g (9.80665 m/s^2), mg (specific force) or m/s
    # (velocity increments per row, like the gyro's).
    unit: m/s^2
    axes:
      - {column: 4, points: backward}   # accX(backward)
      - {column: 3, points: right}      # accY(right)
      - {column: 2, points: down}       # accZ(down)

# REQUIRED. The wheel odometer.
odometer:
  # REQUIRED. Distance per pulse [m], > 0; written to run.yaml.
  metres_per_pulse: 0.04313
  # REQUIRED (may be empty: []). Cumulative pulse-count columns, one or two wheels
  # (the second becomes odometer.csv count2). An empty list writes no odometer.csv.
  counters:
    - column: 1
      # Counter width in bits (2..62). The counter wraps at 2**bits and is
      # unwrapped: the step (raw_k - raw_k-1) mod 2**bits must be at most
      # max_step_pulses, else the line is an error (a count going backwards or a
      # garbled value). Without bits the count must simply never decrease.
      bits: 16
      # Raw values are two's-complement signed (-2**(bits-1) .. 2**(bits-1)-1)
      # rather than 0 .. 2**bits-1. Default false.
      signed: false
      # Largest plausible step between two rows, >= 1 and below 2**(bits-1).
      # Default 2**(bits-1) - 1 (32767 for 16 bits). At 200 Hz and 0.043 m/pulse,
      # 50 pulses a row would be 430 m/s.
      max_step_pulses: 50

# Optional. run.yaml values an importer cannot read from the log. Same key names
# and meaning as run.yaml (configs/run_example.yaml); the defaults are the thesis'
# 3DM-GX3-45 and DuctRunner values. Check them before estimating.
run:
  imu:
    gyro_noise_deg_per_s_rthz: 0.03        # default 0.03
    gyro_bias_instability_deg_per_h: 18    # default 18
    accel_noise_m_per_s2_rthz: 0.0008      # default 0.0008
    accel_bias_instability_m_per_s2: 0.0004  # default 0.0004
    bias_correlation_time_s: 100           # default 100
  odometer:
    velocity_noise_m_per_s: 0.021          # default 0.021
    scale_error: 0.013                     # k, measured = (1 + k) true; default 0
    lever_arm_b_m: [0.25, 0.05, 0.03]      # IMU -> wheel contact, FRD; default [0, 0, 0]
  gnss:
    lever_arm_b_m: [0.0, 0.0, 0.0]         # IMU -> the point gnss.csv positions; default [0, 0, 0]
  output:
    crs: EPSG:32651                        # projected CRS for outputs; default none
  stationary_s: [[0, 30], [130, 160]]      # still windows [s]; default: detected from the IMU
