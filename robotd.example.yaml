# robotd configuration: every key, with its unit, default and what goes wrong when it is off.
# Copy to robotd.yaml and edit. Units are in the key names; angles are in degrees here (radians
# inside the code). Unknown keys are errors (typos never fall back silently to a default), and
# every number has a range (given below as lo..hi; the reasons are in docs/configuration.md).
# The file must be UTF-8 text, plain YAML data (no tags), at most 1 MiB.
# Sections robot, camera, corridor and initial_pose are required; the others may be left out.
# Full reference: docs/configuration.md.

robot:
  # Nominal wheel radius, m. Required, 0.005..1. The filter estimates each wheel's scale correction
  # (k_r, k_l) but starts from this: a value off by more than a few % makes the first metres of
  # odometry wrong until vision has corrected the scale.
  wheel_radius_m: 0.05
  # Nominal distance between the wheels' contact points, m. Required, 0.02..5. Off by x % turns every
  # heading change by x % until the filter's k_b has converged (a few turns).
  wheel_base_m: 0.30
  # Encoder ticks per wheel revolution (after any gearing), count. Required, 1..16777216. Wrong here means
  # every distance is scaled wrongly by the same factor (common scale is poorly observable).
  ticks_per_rev: 2048
  # Fastest a wheel can turn, m/s. Default 1.0 (at most 10). Encoder increments faster than 1.5x this are
  # rejected as glitches; too low rejects real motion, too high lets counter glitches through.
  max_wheel_speed_mps: 1.0
  # The robot's overall width, m. Default 0.36 (0.02..5). Goals closer to a wall than half of it
  # plus navigation.wall_margin_m are refused; too small lets the robot scrape the walls.
  width_m: 0.36

camera:
  # ROS camera_info YAML of the camera, a path relative to this file. Required. A calibration of
  # another camera gives wrong yaw (fx) and wrong lateral position (K, distortion). Models:
  # plumb_bob, rational_polynomial, equidistant (fisheye); distortion_coefficients is required.
  # Images must be raw (not rectified): rectification_matrix and projection_matrix are ignored.
  calibration: camera_info.yaml
  # Optical centre above the floor, m. Required; must be below corridor.height_m. Off by x %
  # scales every floor-corner lateral estimate by x %.
  height_m: 0.30
  # Downward tilt of the camera, deg (positive looks down). Required; |pitch| < 90. Only the
  # prior for the vanishing point's row: vision measures the actual pitch in every image.
  pitch_deg: 3.0
  # Optical centre ahead of the wheel-axle midpoint, m. Default 0.0 (-5..5). Off makes lateral estimates
  # wrong by (error x sin yaw) while the robot is turned.
  forward_m: 0.0
  # Optical centre left of the wheel-axle midpoint, m. Default 0.0 (-5..5). Off shifts every lateral
  # estimate by the error.
  left_m: 0.0
  # Where images come from. Default v4l2:/dev/video0. One of v4l2:DEVICE, files:DIR (an image
  # sequence; a relative DIR resolves against this file) or sim[:ENDPOINT] (the simulator).
  source: v4l2:/dev/video0
  # Capture size, px (16..8192). Default: the calibration's image size. Another size with the same aspect
  # ratio scales the calibration; a different aspect ratio is an error.
  width_px: 640
  # Capture height, px. Default: the calibration's.
  height_px: 480
  # Frames per second requested from the camera, Hz. Default 30 (0.1..1000). More frames than vision can
  # process are dropped (the newest is kept); fewer slow the lateral corrections.
  fps: 30
  # Pixel format requested from a V4L2 camera: MJPG or YUYV. Default MJPG. YUYV at 640x480
  # exceeds USB 2 bandwidth at 30 fps on many cameras.
  pixel_format: MJPG
  # Exposure: auto, or a fixed exposure time in ms (up to 10000). Default auto. Long exposures blur lines while
  # turning; auto exposure may flicker under fluorescent lights.
  exposure: auto

corridor:
  # Wall-to-wall width, m. Required, 0.3..100. Off by x % shifts lateral estimates near the walls and
  # confuses the corner matching when far off.
  width_m: 2.0
  # Floor-to-ceiling height, m. Required, 0.3..100. Used by the ceiling corners; off biases them.
  height_m: 2.6
  # Where the corridor ends, m along x: its end walls. Default null (open ends); give both or
  # neither, at least 1 m apart. Goals beyond them (less the robot's half width and the margin)
  # are refused; the simulator builds and renders the end walls.
  start_x_m: null
  # (the far end wall: see start_x_m above)
  end_x_m: null

initial_pose:
  # Start position along the corridor, m (x_m), and from the centreline, left positive, m (y_m).
  # Required. A wrong y is corrected by the first accepted images if y_std_m covers the error;
  # otherwise those images are rejected as outliers.
  x_m: 0.0
  # (y: see x_m above.)
  y_m: 0.0
  # Start heading from the corridor's +x axis, counter-clockwise, deg. Required. Must be right to
  # within 90 deg: vision cannot tell facing +x from facing -x.
  yaw_deg: 0.0
  # Standard deviation of x_m, m. Default 0.05. Large values mean an unknown start. Too small
  # (for y and yaw) and the filter rejects the images that would correct it.
  x_std_m: 0.05
  # Standard deviation of y_m, m. Default 0.05.
  y_std_m: 0.05
  # Standard deviation of yaw_deg, deg. Default 2.0.
  yaw_std_deg: 2.0

mcu:
  # Serial port of the microcontroller, or any pyserial URL (e.g. the simulator's pty).
  # Default /dev/ttyACM0.
  url: /dev/ttyACM0
  # Serial speed, baud. Default 115200. Must match the firmware or nothing decodes.
  baudrate: 115200
  # How often wheel commands are sent, Hz, 1..1000. Default 50 (the acceleration ramp advances
  # one step per command).
  command_rate_hz: 50
  # The MCU stops the wheels when no command arrived for this long, s, 0.01..10, longer than one
  # command period. Default 0.25 (12 commands; 0.25 m at 1 m/s after the host died). Too short
  # stutters on a loaded host; too long drives on after the host died.
  command_timeout_s: 0.25
  # Odometry is marked stale (and the robot stopped) when no encoder sample came for
  # transport_latency_s plus this many of the MCU's sample periods (it announces its period in
  # the handshake). Default 2.
  stale_after_periods: 2
  # Longest time the serial transport holds received bytes before the host can read them, s.
  # Default 0.03: FTDI-type USB-serial bridges deliver every 16 ms (their latency timer), plus USB
  # polling, Python's 5 ms GIL switch interval and scheduling; USB CDC and a Pi's UART need less.
  # Raise it for ser2net over a network (docs/hardware.md).
  transport_latency_s: 0.03
  # Or a fixed stale time instead, s; overrides the two above. Default null (unset).
  stale_after_s: null

fusion:
  # Variance of each wheel's travel per metre it travels (kappa), m^2/m. Default 1e-5 (a 1 m run
  # has a 3 mm std per wheel). Too small: the filter trusts odometry, rejects good images and
  # becomes inconsistent; too large: the pose follows image noise.
  wheel_noise_m2_per_m: 1.0e-5
  # Random-walk variance added per metre travelled to the wheel scales k_r, k_l, 1/m. Default
  # 1e-8. Larger tracks changing tyres/loads faster but makes the estimates noisier.
  wheel_scale_walk_per_m: 1.0e-8
  # The same for the wheel-base scale k_b, 1/m. Default 1e-8.
  wheel_base_walk_per_m: 1.0e-8
  # Initial std of k_r and k_l (0.03 = 3 %). Default 0.03. Smaller than the real error and the
  # scales never converge; larger and the first heading corrections are noisy.
  wheel_scale_std: 0.03
  # Initial std of k_b. Default 0.05.
  wheel_base_scale_std: 0.05
  # How late an image's result may arrive behind the newest encoder sample, s. Default 1.0.
  # Later results are rejected (counted as older_than_history). Memory grows with it.
  history_s: 1.0
  # Bound on buffered encoder samples whatever their rate, count. Default 4096 (about 3 MB);
  # 2..100000 (720 bytes each).
  # At 1 kHz, 4096 covers history_s up to 4 s.
  max_history_samples: 4096
  # Longest plausible interval between encoder samples, s. Default 0.5. A longer forward jump
  # is rejected as a clock glitch (two agreeing samples re-anchor the filter).
  max_encoder_gap_s: 0.5
  # Tick counters wrap at this value, count. Default 4294967296 (uint32). Wrong: every wrap
  # looks like a huge jump and is rejected.
  tick_modulus: 4294967296
  # Prior probability that an image's estimate is valid (the Bayesian test's p0). Default 0.9.
  vision_valid_probability: 0.9
  # Posterior probability of validity above which an estimate is applied. Default 0.5. Higher
  # rejects more outliers but also good images after the filter has drifted.
  vision_accept_probability: 0.5
  # Yaw extent of the outlier hypothesis, deg (its lateral extent is corridor.width_m). Default
  # 180 (vision measures yaw modulo 180 deg).
  outlier_yaw_range_deg: 180.0
  # How the errors of vision on a real camera behave beyond the covariance it reports for one frame
  # (docs/fusion.md, "Realistic vision"; the defaults are for the pipeline on a real camera, fitted to
  # the York Urban photographs and the rendered runs' frame-to-frame correlation). Factor on each
  # vision covariance, in the test and the update: a frame's error variance over the reported one.
  # Default 2.2 (>= 1); 1 trusts the reported covariance.
  vision_covariance_scale: 2.2
  # Further factor in the update only (>= 1). Default 1 (the correlation is modelled by the two keys
  # below); a filter without them (vision_correlated_share 0) may use 1 + 2 share phi / (1 - phi),
  # phi = exp(-1 / (fps x tau)) instead.
  vision_update_scale: 1.0
  # Share of that variance which is the error of the scene in view, held from frame to frame: the
  # filter estimates it as a hidden error state, so frames of one scene count as one. Default 0.46
  # (0..0.99); 0: every frame independent (the plain EKF).
  vision_correlated_share: 0.46
  # Wheel travel over which that scene error renews (correlation length), m. Default 0.45
  # (0.01..100): the renders' 1.1 s at 0.4 m/s. At rest it is held.
  vision_correlation_m: 0.45

vision:
  # Side of the segmented Hough transform's tiles, px. Default 32 (8..128). Smaller follows short edges,
  # larger collects more votes per line piece.
  tile_px: 32
  # Angle bins over 180 deg per tile, count. Default 64 (about 2 x tile_px; 8..1024).
  n_theta: 64
  # Canny hysteresis thresholds on the Sobel magnitude. Defaults 40 and 100; low must be < high.
  # Lower finds fainter corners but also floor texture.
  canny_low: 40.0
  # Upper Canny threshold (edges above it seed the hysteresis). Default 100.
  canny_high: 100.0
  # false: no camera is opened and no vision kernel compiled; the daemon runs on odometry alone
  # (safety.max_blind_distance_m then stops every goal after that distance unless it is null).
  # Default true.
  enabled: true

api:
  # Where the daemon publishes (PUB: pose, odom, vision, status, event) and takes requests
  # (ROUTER), see docs/api.md. Default null: ipc://RUNTIME/pub.sock and ipc://RUNTIME/cmd.sock,
  # RUNTIME being $RUNTIME_DIRECTORY (systemd's RuntimeDirectory=, /run/robotd), else
  # $XDG_RUNTIME_DIR/robotd. tcp://127.0.0.1:PORT is local too; any other tcp:// address is
  # refused at start-up unless both CURVE keys below are set.
  pub_endpoint: null
  # (cmd_endpoint: see pub_endpoint above.)
  cmd_endpoint: null
  # Publish every Nth pose, count. Default 1 (one pose per encoder sample). Raise it to save CPU
  # and bandwidth on slow links; odom and vision are not decimated.
  pose_decimation: 1
  # How often the status message is published, Hz. Default 1.
  status_rate_hz: 1.0
  # Messages queued per subscriber / per requesting client before the daemon drops, count.
  # Default 1000. A subscriber that never reads costs memory up to this bound, then nothing.
  send_hwm_messages: 1000
  # Requests queued from all clients before ZeroMQ stops reading from them, count. Default 1000.
  receive_hwm_messages: 1000
  # Largest request frame, bytes (>= 256). Default 65536. A client sending a larger one is
  # disconnected by ZeroMQ without a reply (counted as a disconnect).
  max_message_bytes: 65536
  # CURVE: the server's secret key file (NAME.key_secret, from `robotctl keygen DIR`), relative to
  # this file. Default null (no encryption). Needs curve_allow_dir too.
  curve_secret_key_file: null
  # CURVE: directory of the allowed clients' public key files (*.key). Clients with any other key
  # get nothing (logged, counted as denied). Read at start-up.
  curve_allow_dir: null

log:
  # Where the daemon records its runs (robotd-YYYYmmdd-HHMMSS-NNN.log, UTC start time and part),
  # relative to this file or absolute. Default null: nothing is recorded. Under systemd:
  # /var/lib/robotd/logs (StateDirectory=). An unwritable directory or a full disk stops
  # recording with an event and an error in status; the robot keeps localising.
  directory: null
  # A file is closed and the next part opened at this size, bytes (>= 1 MiB). Default 256 MiB.
  max_file_bytes: 268435456
  # Newest files kept in the directory, count (>= 1). Default 20; older ones are deleted.
  keep_files: 20
  # Record every Nth camera frame, count. Default 10 (3 a second at 30 fps); 0 records none.
  # Vision results are always recorded, so a replay reproduces the run without frames.
  frames_every_n: 10
  # How recorded frames are stored: jpeg (small, lossy), png (lossless, ~3x jpeg) or mono8 (raw,
  # 300 KB per 640x480 frame). Default jpeg. Re-measuring a jpeg frame gives slightly other results.
  frame_encoding: jpeg
  # JPEG quality, 1-100. Default 90.
  jpeg_quality: 90
  # The log is handed to the operating system this often, s (0.01-1). Default 0.5: a SIGKILL or
  # power cut loses at most this much.
  flush_interval_s: 0.5

safety:
  # Teleop commands are clipped to these speeds: linear, m/s (default 0.5) ...
  max_linear_mps: 0.5
  # ... and angular, rad/s (default 1.5). Goals drive within these too.
  max_angular_radps: 1.5
  # Wheel speeds change by at most this much per second, m/s^2. Default 0.5. A stop (any
  # cause) commands zero at once; the MCU link's own ramp still bounds the deceleration.
  max_accel_mps2: 0.5
  # No encoder sample handled for this long, s: the wheels are stopped and motion refused until
  # samples are back. Default 0.25 (50 samples at 200 Hz).
  odometry_stale_s: 0.25
  # The systemd watchdog is pinged only while the event loop ticks and (with the link up) encoder
  # samples are handled within this bound, s. Default 0.5.
  health_bound_s: 0.5
  # During a goal the robot stops and the goal fails when the fused lateral standard deviation
  # grows beyond this, m (default 0.10) ...
  max_lateral_std_m: 0.10
  # ... or the yaw standard deviation beyond this, deg (default 5.0) ...
  max_yaw_std_deg: 5.0
  # ... or the robot has driven this far, m, since the last accepted image (default 3.0; null:
  # no limit, for odometry-only runs). Odometry drifts without vision; too large drives blind.
  max_blind_distance_m: 3.0

navigation:
  # Forward speed of follow and go_to goals, m/s. Default 0.4; at most safety.max_linear_mps.
  # A follow goal may ask for less with speed_mps.
  cruise_mps: 0.4
  # Peak turn rate of turns in place, rad/s. Default 1.0; at most safety.max_angular_radps.
  turn_radps: 1.0
  # Angular acceleration of turns in place, rad/s^2. Default 2.0. Too high slips the wheels.
  angular_accel_radps2: 2.0
  # Goals are refused closer than robot.width_m / 2 plus this to a wall, m. Default 0.10.
  wall_margin_m: 0.10
  # A goal position is reached within this distance, m. Default 0.02.
  position_tolerance_m: 0.02
  # A goal heading is reached within this angle, deg. Default 1.0.
  yaw_tolerance_deg: 1.0
  # goal_progress events are published this often during a goal, Hz. Default 2.
  progress_rate_hz: 2.0
  # This many vision results rejected in a row and the robot counts as not localised: goals are
  # refused (and a running one fails) until a result is accepted or set_pose is sent. Default 15
  # (half a second at 30 frames/s).
  max_vision_rejections: 15
