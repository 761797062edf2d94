# Parameters of the bevrender_ros localizer node (generated from bevrender_ros/params.py
# by scripts/update_generated_docs.py; a test checks it). Keyed /** so that it applies
# under any node name and namespace. The map and calibration paths point at the demo
# world that `make demo` creates, relative to the repository; set your own map and
# calibration (absolute, package://PKG/PATH, or relative; see README "Parameters").
# The classical baseline: inverse perspective mapping, per-frame luma matching, each fix
# cross-checked on the green share (matcher.cross_check_m).
#   ros2 run bevrender_ros localizer --ros-args --params-file config/localizer_ipm.yaml
/**:
  ros__parameters:
    # Aerial map: GeoTIFF (.tif) or the .yaml sidecar of a PNG/JPG. Absolute, package://PACKAGE/PATH (in its share directory) or relative (to the working directory, else to the bevrender_ros share directory).
    map_path: '.cache/demo_world/map.tif'
    # Easting, northing of the map frame origin in the map's CRS; [0, 0] = the map's south-west corner.
    map_origin_utm: [0.0, 0.0]
    # Refuse maps with more pixels than this (checked before decoding).
    map_max_pixels: 400000000
    # Camera calibration YAML (cameras.yaml): names, topics, intrinsics, T_base_cam, in rig order (bevrender calibrate writes one from a recording). Absolute, package://PACKAGE/PATH (in its share directory) or relative (to the working directory, else to the bevrender_ros share directory).
    cameras_file: '.cache/demo_world/cameras.yaml'
    # 'raw' subscribes to sensor_msgs/Image on each camera topic; 'compressed' to CompressedImage on <topic>/compressed.
    image_transport: 'raw'
    # VIO odometry (nav_msgs/Odometry, odom -> base_link).
    odom_topic: 'vio/odom'
    # Largest spread of the camera stamps in one frame (s).
    sync_slop_s: 0.05
    # Messages kept per camera while waiting for partners.
    sync_queue_size: 5
    # Complete frames waiting for the worker. 1: the newest frame replaces a waiting one (dropped_busy), the lowest latency for a live vehicle. More: frames queue up and the oldest is dropped only when the queue is full, for bag replays where every frame should be localized (latency then grows while the worker catches up).
    frame_queue_size: 1
    # Stop publishing fixes when the newest VIO pose is older than this relative to the image stamp (s).
    vio_timeout_s: 1.0
    # BEV renderer: 'bevrender' (the network, default: the shipped model and the matching chosen for it unless model_path, gray_weights, map_blur_m or fusion_frames say otherwise), 'ipm' (ground-plane projection, the classical baseline) or 'ipm-accum' (IPM fused over recent frames).
    renderer: 'ipm'
    # Exported TorchScript model (bevrender export); its BEV geometry and camera calibration must match cameras_file. Absolute, package://PACKAGE/PATH (in its share directory) or relative (to the working directory, else to the bevrender_ros share directory).
    model_path: ''
    # Frames in the rolling window (bevrender, ipm-accum).
    window_frames: 10
    # Longest time span of the rolling window (s).
    window_seconds: 5.0
    # Side of the square, heading-up search region around the prior (m).
    search_m: 200.0
    # NCC variant: 'ccoeff_normed' (zero-mean, default) or 'ccorr_normed' (the paper's); the OpenCV names TM_CCOEFF_NORMED / TM_CCORR_NORMED are accepted in code.
    ncc_method: 'ccoeff_normed'
    # Half-range of a heading search around the prior (deg); 0 disables it.
    yaw_search_deg: 0.0
    # Reject matches whose peak NCC is below this (default 0.3 for ccoeff_normed, 0.95 for ccorr_normed).
    min_score: 0.3
    # Reject matches whose peak-to-sidelobe ratio, (peak - mean) / std of the NCC surface outside the exclusion radius, is below this.
    min_sharpness: 3.0
    # Reject fixes farther than this from the prior (m); the filter's Mahalanobis gate usually decides first.
    max_jump_m: 25.0
    # Weights of red, green, blue in the single-channel image that is matched (map and BEV alike; normalised to sum 1): luma by default, red for the shipped network, whose renders carry the terrain in red.
    gray_weights: [0.299, 0.587, 0.114]
    # Match the weighted channel divided by the brightness (R + G + B): a chromaticity that shadows and exposure do not change (map and BEV alike; e.g. gray_weights [0, 1, 0]: the green share).
    gray_chromaticity: false
    # Gaussian low-pass of the map before matching, sigma (m): brings the map to a smooth render's level of detail; 0 = none.
    map_blur_m: 0.0
    # Average the NCC surfaces over this effective number of frames, each carried by the VIO motion, before the peak is found and gated; 1 = every frame alone (the paper).
    fusion_frames: 1.0
    # Keep a filtered map <- odom correction and centre each search on it; false centres every search on VIO alone (the paper).
    use_filter: true
    # x, y (m) and yaw (rad, ROS) of base_link in map to start from; used when set_initial_pose is true. Otherwise the node waits for the initialpose topic.
    initial_pose: [0.0, 0.0, 0.0]
    # Start from initial_pose instead of waiting for initialpose.
    set_initial_pose: false
    # Standard deviations of x, y (m) and yaw (rad) of the initial pose.
    initial_pose_sigma: [3.0, 3.0, 0.05]
    # Frame id of the published poses.
    map_frame: 'map'
    # Frame id of the vehicle body.
    base_frame: 'base_link'
    # Period of the /diagnostics status (s, on the steady clock: the status keeps coming while sim time stands still).
    diagnostics_period_s: 1.0
    # GeoTIFF, VRT and tile-folder maps are read window by window (map_max_pixels then limits PNG/JPG maps only): decoded 256 px tiles kept per layer (RGB and the gray copy; 64 = 16 MB; a rotated 200 m search region needs up to 36).
    map_cache_tiles: 64
    # Terrain heights of the map area (a DTM): a single-band GeoTIFF or VRT in the map's CRS, metres, any resolution (1-10 m/px is typical). With it the IPM renderers project onto the terrain under the search centre, tilted by the VIO's roll and pitch (its odom frame must be gravity-aligned, as VIO's is); empty = the ground is the plane of base_link (flat land). The network renderer does not use it. Absolute, package://PACKAGE/PATH (in its share directory) or relative (to the working directory, else to the bevrender_ros share directory).
    dem_path: ''
    # ROS time (s) at which initial_pose holds; it is tied to the VIO pose interpolated there. 0 = the stamp of the first camera image.
    initial_pose_stamp: 0.0
    # Refuse VIO and initial poses whose x, y or z is farther than this from 0 (m).
    max_position_m: 100000.0
    # Refuse a VIO pose that implies a speed above this since the last accepted one (m/s); five such poses in a row that agree with each other are taken as a VIO re-initialisation.
    max_vio_speed_mps: 40.0
    # Refuse orientations whose quaternion norm is off 1 by more than this.
    quaternion_norm_tolerance: 0.1
    matcher:
      # NCC implementation: 'fft' (the package's masked NCC) or 'opencv' (cv2.matchTemplate, the reference; 2-4x slower with a mask).
      backend: 'fft'
      # Step of the heading search (deg).
      yaw_step_deg: 1.0
      # Reject matches whose peak / best score outside the exclusion radius is below this (catches repetitive terrain); 1 disables the test.
      min_peak_ratio: 1.0
      # Half-side of the square around the peak left out of the sidelobe statistics and the second-peak search (m).
      exclusion_radius_m: 5.0
      # Reject a fix whose squared Mahalanobis distance from the prior, under prior plus fix covariance, exceeds this (chi-square, 2 dof).
      max_mahalanobis_sq: 13.8
      # Softmax temperature of the fix covariance, in NCC units.
      temperature: 0.02
      # Floor of the standard deviation along each principal axis of the fix position covariance (m).
      min_sigma_m: 0.1
      # Reject BEV templates with a smaller share of valid pixels.
      min_valid_fraction: 0.2
      # Reject BEV templates whose valid gray values have a smaller standard deviation (gray levels, 0..255): nothing to match on.
      min_template_std: 2.0
      # Also match the BEV on a second cue, the chromaticity of cross_check_gray_weights, and reject a fix whose peak there lies farther than this from the matched one (m; gate 'cross_check'); 0 = off. Per-frame peaks: with fusion_frames > 1 only with cross_check_cue 'ipm'.
      cross_check_m: 0.5
      # Weights of red, green, blue of the cross-check cue (matched as a chromaticity, see gray_chromaticity; default the green share).
      cross_check_gray_weights: [0.0, 1.0, 0.0]
      # The BEV that the cross-check matches: 'render', the renderer's own (its per-frame peaks, so not with fusion_frames > 1); 'ipm', a ground-plane projection of the same frame's images, which also checks the fixes of fused surfaces frame by frame (the network's).
      cross_check_cue: 'render'
      # A fix that passes the cross-check takes the cross-check cue's peak as its position, with that peak's own covariance (cross_check_cov_scale, cross_check_min_sigma_m): the first cue finds the place, the second pins it. Only where the BEVs stand on the terrain (dem_path): on the plane of base_link that peak is biased on hilly ground.
      cross_check_refine: false
      # With cross_check_cue 'ipm': the check counts only if the IPM view's luma peak, searched around the check cue's peak, lies within this of it (m; else gate 'cross_check'): the check's two IPM cues agree. With cross_check_refine the fix then takes that luma peak and its covariance. 0 = off.
      cross_check_confirm_m: 0.0
      # With cross_check_cue 'ipm': while the estimate is unconfirmed (or lost by fixes that disagree with it), a frame whose own match is no fix is also searched on the IPM view with IPM's matching (luma, per frame, its green-share check). Its fixes are evidence only: one that disagrees with the estimate counts towards lost, and while lost they re-acquire as IPM's would (they do not end a state lost for want of fixes alone); one that agrees with it confirms the estimate but is not fused.
      cross_check_finds: false
      # Factor on the standard deviations of the cross-check peak's softmax covariance, before the cross_check_min_sigma_m floor (used with cross_check_refine).
      cross_check_cov_scale: 0.5
      # Floor of the standard deviation along each principal axis of the cross-check peak's covariance (m; used with cross_check_refine).
      cross_check_min_sigma_m: 0.1
      # Threads for the FFTs of the NCC (-1 = all cores).
      fft_workers: 1
      # Factor on the standard deviations of the softmax covariance, before the min_sigma_m floor (calibrated: bench/calibrate_covariance.py).
      cov_scale: 0.5
      # Peak NCC below which the covariance grows as (1 - s^2) / s^2 does from this score to the peak score s (0 = off).
      score_cov_reference: 0.5
      # Half-side of the square around the peak over which the softmax covariance is taken (m); 0 = the whole surface.
      cov_window_m: 5.0
      # A further factor on the standard deviations when the surface was fused over frames (fusion_frames > 1): the mean of the surfaces locates the peak better than its width says.
      fused_cov_scale: 0.47
    filter:
      # Chi-square probability of the Mahalanobis gate: a fix whose innovation falls outside it is an outlier.
      gate_probability: 0.999
      # Reweighting of accepted fixes: 'none', 'huber' or 'cauchy'.
      robust: 'huber'
      # Scale of the robust loss in Mahalanobis units (sigmas): fixes beyond it are down-weighted (Huber: weight k / d; Cauchy: 1 / (1 + d^2 / k^2)).
      robust_k: 2.0
      # VIO position random walk per metre travelled, along each axis (m / sqrt(m)); 0.25 gives 2.5 m after 100 m.
      drift_xy_per_sqrt_m: 0.25
      # VIO heading random walk per metre travelled (rad / sqrt(m)).
      drift_yaw_per_sqrt_m: 0.002
      # VIO position random walk per second, also at rest (m / sqrt(s)).
      drift_xy_per_sqrt_s: 0.01
      # VIO heading random walk per second (rad / sqrt(s)).
      drift_yaw_per_sqrt_s: 0.0005
      # Standard deviation of the VIO's scale error when the filter starts (fraction of the distance: 0.02 = 2 %); the filter then estimates the scale from fixes far apart. 0 takes odometry distances as exact.
      scale_sigma: 0.03
      # Random walk of the VIO's scale error per metre travelled (1 / sqrt(m)); used only with scale_sigma > 0.
      scale_per_sqrt_m: 0.0001
      # Heading standard deviation assumed when the filter starts from a fix without heading covariance (rad).
      init_sigma_yaw_rad: 0.1
    supervisor:
      # Travel over which fixes of the same terrain count as one (m).
      correlation_m: 20.0
      # Cap of the covariance inflation factor for correlated fixes.
      max_inflation: 100.0
      # Travel covered by the sequence-consistency window, the rejected fixes and the cross-check's verdicts the supervisor keeps (m).
      window_m: 100.0
      # Fixes kept in the sequence-consistency window at most.
      window_fixes: 400
      # Chi-square probability of the window's consistency test.
      consistency_probability: 0.999
      # Independent, mutually consistent fixes the window must hold before its newest is fused (1: every fix that passes the tests alone).
      confirm_fixes: 2
      # Travel the fixes confirming a jump must span (m): a fix that would move the estimate further than its own covariance and the VIO drift over this travel allow is fused only when confirm_fixes fixes offered since the last fused one, this far apart, agree with it.
      confirm_span_m: 10.0
      # Travel without a fused fix after which the state is degraded (m).
      degraded_after_m: 60.0
      # Filtered position standard deviation (largest axis) above which the state is degraded (m).
      degraded_sigma_m: 10.0
      # Consecutive quality fixes rejected by the filter's gate before the state is lost.
      lost_after: 6
      # Travel those rejections must span (m).
      lost_min_distance_m: 15.0
      # Filtered position standard deviation above which the state is lost (m).
      lost_sigma_m: 40.0
      # Travel without a fused fix after which the state is lost (m): the estimate may have left the search region, so the search widens.
      lost_after_m: 200.0
      # Side of the search region while lost (m).
      lost_search_m: 400.0
      # Travel from the initial pose without a single fix agreeing with it (nor reacquire_fixes peaks the cross-check judged that agree with it and with each other over reacquire_min_distance_m) after which the search widens to doubt_search_m until one agrees (m).
      doubt_after_m: 60.0
      # Side of the search region while no fix has agreed with the initial pose (m).
      doubt_search_m: 260.0
      # Mutually consistent fixes needed to re-acquire.
      reacquire_fixes: 4
      # Travel the re-acquiring fixes must span (m).
      reacquire_min_distance_m: 15.0
      # Of the peaks the matcher's cross-check judged since the last fused fix that agree with a re-acquisition's place, at least half must have the cross-check cue's peak within this (m) for it to re-acquire: its cue then bears out the place, where a wrong place's peaks see noise all over the cue's search.
      reacquire_check_m: 10.0
      # Travel over which the agreeing fixes must spread to re-acquire where the cross-check cue does not bear the place out (reacquire_check_m); such a re-acquisition is unconfirmed (degraded) until fused fixes or the cue confirm it (m).
      reacquire_uncued_m: 40.0
      # Chi-square probability of the VIO bound: once fixes have confirmed the estimate, a fix whose position the filter's covariance (grown by the VIO drift model since the last fused fix) puts outside it counts neither towards lost nor towards re-acquisition: VIO does not jump, a wrong match does.
      vio_bound_probability: 0.999999
      # Share of the candidate fixes (rejected ones for lost, the window's for re-acquisition) that the agreeing cluster must hold.
      min_agree_share: 0.34
      # Of the peaks the matcher's cross-check judged since the last fused fix, the share of those that agree with a jump beyond the VIO drift over confirm_span_m that must have passed it for the jump to be fused (and to end a state lost for want of fixes): a few chance passes among many vetoed peaks of one biased place do not move the estimate. Not with matcher.cross_check_refine, whose fix is the second cue's peak.
      min_check_share: 0.1
