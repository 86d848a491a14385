# adaptive_lio_sam parameters. Names and defaults are LIO-SAM's (ROS 1 `master` params.yaml,
# written for its public "park" bag: VLP-16 + MicroStrain 3DM-GX5-25 + Reach M GPS), so that a
# park-like bag runs with no options. This project's additions are under `interval_policy`.
# Layer a policy on top:  scripts/run BAG --params config/params.yaml --params config/policies/adaptive.yaml
/**:
  ros__parameters:
    # Topics
    pointCloudTopic: "points_raw"          # sensor_msgs/PointCloud2
    imuTopic: "imu_raw"                    # sensor_msgs/Imu
    odomTopic: "odometry/imu"              # IMU-rate odometry (published by imu_preintegration)
    gpsTopic: "gps/fix"                    # sensor_msgs/NavSatFix (LIO-SAM wants navsat odometry; we convert)
    # best_effort (LIO-SAM's SensorDataQoS) matches every driver; reliable loses nothing in
    # transport but needs a reliable publisher (slam_run --lossless sets it for its player)
    sensorQosReliability: "best_effort"

    # Frames
    lidarFrame: "base_link"
    baselinkFrame: "base_link"
    odometryFrame: "odom"
    mapFrame: "map"

    # GPS
    useImuHeadingInitialization: true      # start with the IMU's heading (needed with GPS)
    useGpsElevation: false                 # GPS altitude is usually poor: keep false
    gpsCovThreshold: 2.0                   # m^2, fixes with a larger variance are ignored
    poseCovThreshold: 25.0                 # m^2, GPS factors only when the pose variance exceeds this
    gpsReanchorAgreement: 0.7              # share of the fixes refused for gpsLostAfter that must agree
                                           # on one offset to re-anchor (fewer: multipath, never)

    # Export (save_map service and shutdown)
    savePCD: true                          # write maps + trajectories when map_optimization stops
    savePCDDirectory: ""                   # "" = ./lio_sam_map; scripts/run points it at the run folder
    saveMapResolution: 0.0                 # m, voxel size of saved maps (0 = every point)

    # Sensor
    sensor: velodyne                       # velodyne | ouster | livox
    N_SCAN: 16
    Horizon_SCAN: 1800
    downsampleRate: 1
    lidarMinRange: 1.0
    lidarMaxRange: 1000.0

    # IMU (MicroStrain 3DM-GX5-25)
    imuAccNoise: 3.9939570888238808e-03
    imuGyrNoise: 1.5636343949698187e-03
    imuAccBiasN: 6.4356659353532566e-05
    imuGyrBiasN: 3.5640318696367613e-05
    imuGravity: 9.80511
    imuRPYWeight: 0.01

    # Extrinsics of the park rig (see README, "IMU extrinsics"):
    #   acc_lidar = extrinsicRot * acc_imu (and the gyro)
    #   q_lidar   = q_imu * inverse(quaternion(extrinsicRPY)) (the orientation)
    extrinsicTrans: [0.0, 0.0, 0.0]
    extrinsicRot: [-1.0, 0.0, 0.0,
                    0.0, 1.0, 0.0,
                    0.0, 0.0, -1.0]
    extrinsicRPY: [0.0, -1.0, 0.0,
                   1.0, 0.0, 0.0,
                   0.0, 0.0, 1.0]

    # LOAM features
    edgeThreshold: 1.0
    surfThreshold: 0.1
    edgeFeatureMinValidNum: 10
    surfFeatureMinValidNum: 100

    # Voxel filters
    odometrySurfLeafSize: 0.4
    mappingCornerLeafSize: 0.2
    mappingSurfLeafSize: 0.4

    # Motion constraint for ground robots (LIO-SAM's spelling)
    z_tollerance: 1000.0
    rotation_tollerance: 1000.0

    # Mapping rate: the static policy's interval (LIO-SAM's gate)
    numberOfCores: 1
    mappingProcessInterval: 0.15

    # Surrounding map
    surroundingkeyframeAddingDistThreshold: 1.0
    surroundingkeyframeAddingAngleThreshold: 0.2
    surroundingKeyframeDensity: 2.0
    surroundingKeyframeSearchRadius: 50.0
    # s: keyframes this recent join the local map unthinned (LIO-SAM: 10 s, for turning in
    # place). With dense keyframes (mapping every scan) they stack their hand-off errors into
    # the local map: on park-rig bags 0 cut static 0.1 s ATE by 41 % (README, "Why mapping
    # every scan was the least accurate"); on urban stress bags it was neutral
    surroundingKeyframeRecentSeconds: 10.0
    # most keyframes in the local map (0 = no cap, as LIO-SAM): the recent ones first, then the
    # nearest. One pass of a route needs about 2 x radius / density + the recent window (park
    # soak, minutes 1-9: at most 57); where the route comes back past itself both passes are
    # within the radius (up to 86) and the cycle's cost rose with them (README, "The 10-minute soak")
    surroundingKeyframeMaxCount: 60

    # Loop closure
    loopClosureEnableFlag: true
    loopClosureFrequency: 1.0
    surroundingKeyframeSize: 50
    historyKeyframeSearchRadius: 15.0
    historyKeyframeSearchTimeDiff: 30.0
    historyKeyframeSearchNum: 25
    historyKeyframeFitnessScore: 0.3
    # m of travel after a loop factor before the next loop attempt (0 = every attempt, as LIO-SAM).
    # 5 m on the park soak: 8 loop factors instead of 28 on the revisit, ATE +3.3 % (README)
    loopClosureMinSpacing: 0.0

    # Visualization
    globalMapVisualizationSearchRadius: 1000.0
    globalMapVisualizationPoseDensity: 10.0
    globalMapVisualizationLeafSize: 1.0

    # Scan-to-map registration options (this project; defaults are LIO-SAM's behaviour)
    scan_to_map:
      degeneracy_check: first_iteration    # first_iteration (LIO-SAM) | every_iteration
      reject_linear_planes: false          # true: drop one-arc "planes" of a sparse map
      reuse_correspondences_within: 0.02   # m; 0 = new neighbour search every iteration (LIO-SAM)

    # This project's image projection switch (LIO-SAM has none)
    image_projection:
      deskew: true                         # false only to measure what deskew buys
      skip_gated_scans: true               # no front-end work on scans the mapping gate skips

    # IMU preintegration (this project): odometry/imu_incremental only feeds image projection
    imu_preintegration:
      incremental_odometry_rate: 50.0      # Hz at most; 0 = every IMU message (LIO-SAM)
      # LIO-SAM's correctionNoise. 0.01 rad / 0.02 m trusted the lidar over a poor IMU's
      # integration: stress unit static 0.5 s -32 %, park-rig 0.5 s unchanged (README, "Why long
      # intervals lose on the stress unit")
      correction_rotation_sigma: 0.05      # rad
      correction_translation_sigma: 0.1    # m
      # Estimate a factor on the four IMU noises online: covariance matching of the corrections'
      # innovations, inflate only, capped. Stress unit -29 % at 0.5 s, park-rig +-1 % (README, "Why
      # long intervals lose on the stress unit"); false keeps the configured noises (LIO-SAM)
      adapt_noise: true
      adapt_noise_window: 50               # corrections
      adapt_noise_max_factor: 100.0        # cap on the variance factor (10x the sigmas)
      adapt_noise_gain: 0.1                # per correction, in log of the factor
      # Zero-velocity priors while the lidar poses stand still (non-degenerate matches within
      # the radius and rotation over the span): at start-up they keep a poor IMU's unexplained
      # specific force out of the velocity (README, "Zero-velocity updates"); false: LIO-SAM
      zero_velocity: true
      zero_velocity_radius: 0.02           # m
      zero_velocity_rotation: 0.01         # rad
      zero_velocity_min_span: 0.3          # s
      zero_velocity_sigma: 0.01            # m/s
      # Priors on the initial biases. LIO-SAM's priorBiasNoise is 1e-3 for both; with it the
      # zero-velocity priors push a poor accelerometer's error into the attitude (a 4 deg tilt
      # on the stress unit); 0.1 m/s^2 is a MEMS unit's turn-on bias (about 10 mg)
      prior_acc_bias_sigma: 0.1            # m/s^2
      prior_gyr_bias_sigma: 0.001          # rad/s

    # Interval policy (thesis chapter 3). The policy files in config/policies/ override this.
    interval_policy:
      type: static                         # static | threshold | adaptive | budget
      threshold:                           # eq. 3.6 / 4.2 as in the thesis' figures 4.4-4.5
        short_interval: 0.1                # s, while the uncertainty grows (k_short)
        long_interval: 2.0                 # s, while it shrinks or holds (k_long)
        p1: 0.0                            # m^2/s, long when the trPCov rate <= p1 ...
        p2: 0.0                            # rad^2/s, ... or (combine) the trOCov rate <= p2
        combine: "or"                      # "or" (thesis) | "and"
      adaptive:                            # eq. 3.19-3.21, sigmoid of the weighted rates
        min_interval: 0.1                  # s, I_min
        max_interval: 2.0                  # s, I_max
        alpha: 0.4                         # steepness (thesis)
        beta: 2.0                          # offset (thesis)
        lambda_p: 10.0                     # scale of the normalized trPCov rate
        lambda_o: 10.0                     # scale of the normalized trOCov rate
        w_p: 0.5                           # w_p + w_o = 1
        w_o: 0.5
        rate_normalization: running_scale  # running_scale | none (raw rates, thesis)
        normalization_window: 50           # covariance updates in the running median
        normalization_floor: 1.0e-12       # 1/s, rates below this fraction of the trace are noise
      budget:                              # caps mapping CPU around another policy
        wrapped: adaptive                  # static | threshold | adaptive
        cpu_share: 0.3                     # share of one core for mapping cycles
        window: 20                         # mapping cycles in the cost average
