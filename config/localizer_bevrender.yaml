# Parameters of the bevrender_ros localizer node (generated from bevrender_ros/params.py
# by scripts/update_generated_docs.py; a test checks it). Keyed /** so that it applies
# under any node name and namespace. The map and calibration paths point at the demo
# world that `make demo` creates, relative to the repository; set your own map and
# calibration (absolute, package://PKG/PATH, or relative; see README "Parameters").
# The network renderer (the shipped model, found in the package share) with the
# matcher settings chosen for it (models/bevrender_offroad.md).
#   ros2 run bevrender_ros localizer --ros-args --params-file config/localizer_bevrender.yaml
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
    # BEV renderer: 'bevrender' (the network: the shipped model and the matching chosen for it unless model_path, gray_weights, map_blur_m or fusion_frames say otherwise), 'ipm' (ground-plane projection) or 'ipm-accum' (IPM fused over recent frames).
    renderer: 'bevrender'
    # Exported TorchScript model (bevrender export); its BEV geometry and camera calibration must match cameras_file. Absolute, package://PACKAGE/PATH (in its share directory) or relative (to the working directory, else to the bevrender_ros share directory).
    model_path: 'package://bevrender_ros/models/bevrender_offroad.pt'
    # Frames in the rolling window (bevrender, ipm-accum).
    window_frames: 10
    # Longest time span of the rolling window (s).
    window_seconds: 5.0
    # Side of the square search region around the prior (m).
    search_m: 200.0
    # NCC variant: 'ccoeff_normed' (zero-mean, default) or 'ccorr_normed' (the paper's).
    ncc_method: 'ccoeff_normed'
    # Half-range of a heading search around the prior (deg); 0 disables it.
    yaw_search_deg: 0.0
    # Reject matches whose peak NCC is below this; a negative value selects the method's default (0.3 for ccoeff_normed, 0.95 for ccorr_normed).
    min_score: -1.0
    # Reject matches whose peak-to-sidelobe ratio is below this.
    min_sharpness: 3.0
    # Reject fixes farther than this from the prior (m); the filter's Mahalanobis gate usually decides first.
    max_jump_m: 25.0
    # Weights of red, green, blue in the single-channel image that is matched (map and BEV alike); default luma. The shipped network matches best on red (config/localizer_bevrender.yaml).
    gray_weights: [1.0, 0.0, 0.0]
    # Gaussian low-pass of the map before matching, sigma (m): brings the map to a smooth render's level of detail; 0 = none.
    map_blur_m: 0.0
    # Average the NCC surfaces over this effective number of frames, each carried by the VIO motion, before the peak is found and gated; 1 = every frame alone (the paper).
    fusion_frames: 20.0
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
    # Period of the /diagnostics status (s).
    diagnostics_period_s: 1.0
    # GeoTIFF, VRT and tile-folder maps are read window by window (map_max_pixels then limits PNG/JPG maps only): decoded 256 px tiles kept per layer (RGB and the gray copy; 64 = 16 MB; a rotated 200 m search region needs up to 36).
    map_cache_tiles: 64
    # ROS time (s) at which initial_pose holds; it is tied to the VIO pose interpolated there. 0 = the stamp of the first camera image.
    initial_pose_stamp: 0.0
    # Refuse VIO and initial poses whose x, y or z is farther than this from 0 (m).
    max_position_m: 100000.0
    # Refuse a VIO pose that implies a speed above this since the last accepted one (m/s); five such poses in a row that agree with each other are taken as a VIO re-initialisation.
    max_vio_speed_mps: 40.0
    # Refuse orientations whose quaternion norm is off 1 by more than this.
    quaternion_norm_tolerance: 0.1
