# flash_ros predictor: ROS 2 params file, also read by the ROS-free tools (flash_ros.config.load_config).
# Defaults are the paper's values (Antonello, Dobre et al., Flash).
# Keyed `/**:` (every node name and namespace), so it keeps applying when the node is renamed or
# namespaced by a launch file; load it only into the predictor (launch/predictor.launch.xml does).
/**:
  ros__parameters:
    site: us101            # bundled map (us101 | i80) unless map_path is set
    map_path: ""           # .xodr (OpenDRIVE) or .osm (Lanelet2); empty = share/flash_ros/config/maps/<site>.xodr
    map_origin: auto       # local-frame origin of map_path: auto (its centre when over 10 km out) or "x,y" [m]
    map_projector: Local   # Lanelet2 nodes without local_x/local_y: Local (needs them) | LocalCartesianUTM (UTM) | LocalCartesian
    map_origin_lat: 0.0    # deg, [-90, 90]: Lanelet2 projector origin (not for Local)
    map_origin_lon: 0.0    # deg, [-180, 180]
    model_dir: ""          # expert weights; empty = the bundled weights
    method: flash          # flash | cv | da
    drop_after: 1.0        # s: forget agents unseen for this long
    max_gap: 2.0           # s: a longer gap (or time going backwards) resets all state
    output_dt: 0.1         # s: step of the published trajectories
    qos_depth: 10          # node only: depth of the input and output queues
    publish_markers: true  # node only: publish the RViz/Foxglove MarkerArray
    publish_objects: true  # node only: flash_msgs/PredictedAgents on ~/output/objects
    publish_table: true    # node only: the PointCloud2 prediction table on ~/output/predictions
    publish_autoware: true # node only: PredictedObjects on ~/output/predicted_objects (if the package is importable)
    publish_modes: all     # node only: all | top_k | most_likely: modes per agent in every output (smaller messages)
    publish_top_k: 3       # node only: 1 .. 64 modes per agent with publish_modes top_k
    input_type: table      # node only: table (PointCloud2 object table) | flash (flash_msgs) | autoware (TrackedObjects)
    input_queue: latest    # node only: latest (live: newest frame, older ones dropped and counted) | all (replay)
    max_input_age: 0.0     # node only: s; reject older frames (node clock); 0 = no limit
    map_frame: map         # node only: frame id of the input and of the OpenDRIVE map
    trajectory:
      paper_exact: false    # true = the paper's pure pursuit exactly: fixed l_d, no lateral caps (docs/core.md)
      lookahead: 10.0
      lookahead_time: 2.0   # adaptive lookahead (docs/core.md); ignored in paper mode
      k_speed: 2.0
      k_steer: 2.0
      tau: 5
      dt: 0.1
      horizon: 5.0
      max_accel: 6.0
      max_jerk: 10.0
      max_steer: 0.6
      wheelbase_ratio: 0.6
      rear_ratio: 0.5
      lateral_sigma0: 0.1
      lateral_sigma_rate: 0.26
      calibrated: true      # covariances x the per-horizon scale of <model dir>/calibration.json, if there
    inference:
      sigma_x: 0.4
      sigma_y: 0.4
      sigma_phi: 0.15
      lam: 0.5
      max_alpha: 0.0
      gamma: 0.1            # > 0 (at least 0.001): a goal at probability 0 could never come back
    goals:
      depth: 3
      path_length: 220.0
      path_spacing: 1.0
      offset_min: 0.2
    features:
      radius: 60.0
      max_front: 3
      max_side: 3
      min_front_gap: -1.0
      in_view: true         # false: every agent predicted as if alone (the isolated evaluation)
    gates:                  # plausibility gates at the door (docs/node.md, "Gates")
      max_speed: 90.0       # m/s: |v| above is rejected; jumps needing more start a fresh track
      max_accel: 30.0       # m/s^2: a history fit needing more starts a fresh track
      max_length: 40.0      # m: length in (0, max_length]
      max_width: 6.0        # m: width in (0, max_width]
      map_margin: 200.0     # m: positions farther outside the map extent are rejected
      jump_margin: 5.0      # m: slack of the jump test
      max_objects: 1000     # rows per frame; beyond: the nearest to the map kept, the rest counted
