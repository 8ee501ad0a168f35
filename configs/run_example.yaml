# run.yaml — the metadata file of a graphmap run directory (one survey pass).
#
# The run directory holds, beside this file:
#   imu.csv       t [s], wx wy wz [rad/s], fx fy fz [m/s^2]   (axes: see imu.axes)
#   odometer.csv  t [s], count (cumulative pulses, integer) [, count2]
#   gnss.csv      name, lat lon [deg], h [m ellipsoidal], sigma_e sigma_n sigma_u [m] [, t [s]] [, chainage [m]]
#                 rows named "entry" and "exit" are required; names must be unique
#   markers.csv   optional: t [s], chainage [m]
#   truth.csv     optional: chainage [m], lat lon [deg], h [m]
#   truth_trajectory.csv, sim_truth.yaml   optional, written by the simulator
#
# Rules: key names carry their units and are converted to SI/radians once, on load
# (graphmap.io.parse_run_config). Unknown keys are an error (typos must not pass
# silently). A missing optional key takes the default written next to it here; the
# defaults live in graphmap/io.py as DEFAULT_* constants. Every error names this
# file and the line of the offending key. Numbers may be written 1e-3 or 1.0e-3.
#
# This example is the reference experiment of the thesis (Chapter 6): a 30 m
# W-shaped pipe in Ningbo, a DuctRunner probe with a Microstrain 3DM-GX3-45 IMU.

# REQUIRED. The file format and its version; must be exactly this string.
format: graphmap-run/1

# REQUIRED. A free-text name for the run (used in reports and plots).
name: thesis-w-pipe-a-to-b

# REQUIRED (the block; every key in it is optional). The IMU: axes and noise model.
imu:
  # Axes of the vectors in imu.csv. graphmap's body frame b is FRD: x forward
  # along the pipe, y right, z down. Values are rotated on load,
  # v_b = R_body_from_sensor @ v_sensor.
  #   FRD  — imu.csv is already in the body frame (R = identity).       Default: FRD
  #   FLU  — x forward, y left, z up (R = diag(1, -1, -1)).
  #   a 3x3 matrix R_body_from_sensor, row by row, e.g.
  #        axes: [[1, 0, 0], [0, -1, 0], [0, 0, -1]]
  #        It must be a proper rotation: orthonormal, determinant +1 (tolerance 1e-6).
  axes: FRD
  # Gyro angle random walk (white-noise density) [deg/s/sqrt(Hz)], >= 0.
  # Default 0.03 (3DM-GX3-45). Stored as rad/s/sqrt(Hz).
  gyro_noise_deg_per_s_rthz: 0.03
  # Gyro in-run bias instability [deg/h], >= 0: the stationary sigma of a first-order
  # Gauss-Markov bias. Default 18 (3DM-GX3-45). Stored as rad/s.
  gyro_bias_instability_deg_per_h: 18
  # Accelerometer velocity random walk (white-noise density) [m/s^2/sqrt(Hz)], >= 0.
  # Default 0.0008 (3DM-GX3-45).
  accel_noise_m_per_s2_rthz: 0.0008
  # Accelerometer bias instability [m/s^2], >= 0 (0.04 mg). Default 0.0004.
  accel_bias_instability_m_per_s2: 0.0004
  # Correlation time of both Gauss-Markov biases [s], > 0. Default 100.
  bias_correlation_time_s: 100

# REQUIRED. The wheel odometer.
odometer:
  # REQUIRED. Distance per pulse [m], > 0 (nominal, from the manual).
  metres_per_pulse: 0.04313
  # White noise of the odometer velocity [m/s], >= 0. Default 0.021.
  velocity_noise_m_per_s: 0.021
  # Known scale-factor error k, > -1, in: measured distance = (1 + k) * true distance.
  # The estimators correct it and estimate a residual on top. Default 0.0.
  # (The thesis' baseline calibration read 1.013 m per true metre: k = 0.013.)
  scale_error: 0.0
  # Optional: 1-sigma of that calibration (dimensionless), > 0. It is the prior the
  # pass's own estimate of k starts from: state it only for a calibration made on a
  # baseline with this wheel and tyre (e.g. 0.002 for a fresh 30 m baseline). Default:
  # the estimators' weakly informative 0.05 (fg scale_error_sigma): a nominal
  # metres_per_pulse, a worn tyre or a calibration from another pipe is a few per
  # cent off, and the pass itself (entry and exit fixes) then decides k.
  scale_error_sigma: 0.05
  # Lever arm IMU -> wheel contact point, body frame FRD [m], three numbers.
  # Default [0, 0, 0].
  lever_arm_b_m: [0.25, 0.05, 0.03]

# Optional block. GNSS at the pipe ends.
gnss:
  # Lever arm IMU -> the point whose position gnss.csv gives (antenna or pipe end),
  # body frame FRD [m], three numbers. Default [0, 0, 0].
  lever_arm_b_m: [0.0, 0.0, 0.0]
  # Optional: fixes from RTKLIB .pos solutions of the still occupations instead of rows
  # of gnss.csv, by fix name (entry, exit, control points); paths relative to the run
  # directory. Each is averaged on load as `graphmap import rtklib-pos` does (fixed
  # epochs, outliers rejected, sigma from scatter and reported sd). With entry and exit
  # given here, gnss.csv may be left out. Default: none.
  # pos_files:
  #   entry: entry.pos
  #   exit: exit.pos

# Optional block. Output options.
output:
  # Projected CRS for easting/northing outputs besides local ENU, as pyproj accepts it
  # ("EPSG:32651" = UTM zone 51N; a bare integer 32651 means EPSG:32651). It must be
  # a projected CRS. Default: null (local ENU and lat/lon only). centreline.gpkg is
  # written in this CRS (in WGS 84, EPSG:4979, without one).
  crs: EPSG:32651
  # Spacing [m of chainage] of the stations layer of centreline.gpkg and of
  # stations.geojson (a station every multiple of it, and the end). Default: 1.0.
  station_interval_m: 1.0

# Optional block. Origin of the local ENU navigation frame n. When absent (default:
# null) the origin is the entry fix of gnss.csv. All three keys are required here.
site:
  origin_lat_deg: 29.8030475   # WGS84 latitude [deg], in [-90, 90]
  origin_lon_deg: 121.5567167  # WGS84 longitude [deg], in [-180, 180]
  origin_h_m: 35.05            # ellipsoidal height [m]

# Optional. Windows [t0, t1] [s, on the run's clock] in which the probe stood still
# (zero-velocity factors); each needs t1 > t0. Default: null — detected from the IMU.
# An empty list [] means "no still periods".
stationary_s: [[0, 30], [130, 160]]

# Optional. Length of the straight pipe sections [m], > 0, when known (6 m pipes in
# the thesis experiment). Default: null (unknown).
pipe_section_m: 6

# Optional. Is the pipe laid as straight lengths joined by bends (rigid pipes, a jointed
# duct, the thesis's PVC pipe)? true: the estimator looks for straight sections on its
# first solution and holds them straight (GraphOptions.straight_sections). false: the pipe
# curves continuously (an HDD bore, coiled PE pipe) and no straightness is assumed.
# Default: null = not stated = false, unless pipe_section_m is given (pipes of a known
# length are straight lengths). Stating true for a bore is harmful: its near-straight
# stretches get held straight and the track bends at them (metres on a 400 m bore).
straight_sections: true

# Optional block (every key optional; null = not given). The product installed and its
# limits, for the as-built deliverables (graphmap.asbuilt): bend radius and bending
# strain along chainage with their sigma, depth of cover, the limits check in
# report.html and metrics.json ("asbuilt"), asbuilt.dxf, asbuilt_survey.csv and
# asbuilt_sheet.pdf. pipe_section_m above (the joint length) is a separate key used by
# the estimator; this block changes no estimate. Default: no block (nothing checked;
# curvature is still reported over the default span).
pipe:
  # Outer diameter D of the pipe or duct [m], > 0. Bending strain = D/2 x curvature;
  # the crown (top of the pipe) is the centreline + D/2, and depth of cover is the
  # ground above the crown. Without it: no strain, and cover is measured to the centreline.
  outer_diameter_m: 0.16
  # Allowable (minimum) bend radius of the product [m], > 0. Every stretch whose bend
  # radius is below it is listed, with its chainage, the radius +- sigma and whether the
  # violation is significant at 95 % (one-sided: radius + 1.645 sigma below the limit,
  # from the curvature). Default: null (not checked).
  min_bend_radius_m: 20
  # Allowable bending strain [-], in (0, 1] (0.025 = 2.5 %). Checked as the radius;
  # needs outer_diameter_m. Default: null (not checked).
  max_bending_strain: 0.004
  # Required depth of cover over the crown [m], >= 0. Stretches shallower are listed
  # (needs surface.csv in the run directory). Default: null (not checked).
  min_cover_m: 0.6
  # Span over which curvature is measured [m], > 0: the circle through the centreline
  # at chainage s - span/2, s, s + span/2 (HDD practice: a rod or joint length, 3 m;
  # in-line inspection uses similar chords). Shorter spans resolve tighter bends but
  # have larger sigma. Default: 3.
  curvature_span_m: 3
  # Spacing of the chainage ticks and labels in asbuilt.dxf and asbuilt_sheet.pdf [m],
  # > 0. Default: 10.
  tick_interval_m: 10

# surface.csv (optional file in the run directory, not a key): ground points for the
# depth of cover, columns lat, lon [deg], h [m, ellipsoidal like gnss.csv] and optional
# sigma_u [m] — e.g. a GNSS walk over the route. Each point is projected onto the
# estimated route in plan; points more than 2 m from it are not used
# (graphmap.asbuilt.SURFACE_MAX_OFFSET_M), and the ground under the centreline is
# interpolated linearly along chainage between the points used. Never extrapolated:
# before the first point, after the last and across a gap of more than 10 m between two
# (SURFACE_MAX_GAP_M) the depth is null, and the report says which stretches are
# not covered. Depth sigma = sqrt(sigma_u(centreline)^2 + sigma_u(ground)^2); without
# a sigma_u column the ground is taken as exact (the report says so).
