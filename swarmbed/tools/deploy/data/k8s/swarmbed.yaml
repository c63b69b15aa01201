# swarmbed 0.1.0: run corridor of 'paper_corridor', 3 robots in 2 zone(s)
# kubectl apply -f secrets.yaml -f swarmbed.yaml
apiVersion: v1
kind: Namespace
metadata:
  name: swarmbed
  labels:
    app.kubernetes.io/part-of: swarmbed
    swarmbed.io/run: corridor
---
apiVersion: v1
kind: ConfigMap
metadata:
  name: scenario
  namespace: swarmbed
  labels:
    app.kubernetes.io/part-of: swarmbed
    swarmbed.io/run: corridor
data:
  scenario.toml: |
    name = "paper_corridor"
    description = "Sect. IV: take off, fly under the ceiling beacon, switch reference, perch on the far side"
    duration_s = 25.0
    seed = 1
    clock = "lockstep"
    faults = []
    targets = []

    [room]
    floor_z_m = 0.0
    ceiling_z_m = 2.5
    walls = []
    polygons = [[[-0.5, -1.7], [11.5, -1.7], [11.5, 1.7], [-0.5, 1.7]]]
    perch_areas = []
    free_area = []

    [[robots]]
    id = 0
    role = "base"
    x_m = 0.0
    y_m = 0.0
    yaw_deg = 0.0
    state = "landed"
    nav_m = [6.0, 0.0, 1.0]
    scanner = false

    [[robots]]
    id = 1
    role = "beacon"
    x_m = 6.0
    y_m = 0.0
    yaw_deg = 0.0
    state = "perched"
    nav_m = [2.0, 0.0, 0.0]
    scanner = false

    [[robots]]
    id = 2
    role = "explorer"
    x_m = 0.7
    y_m = 0.0
    yaw_deg = 0.0
    state = "landed"
    scanner = false

    [swarm]
    explorers = 0
    cluster_spacing_m = 0.7
    cluster_offset_m = [0.8, 0.0]

    [world]
    physics_hz = 500
    watchdog_s = 5.0

    [world.airframe]
    radius_m = 0.25
    height_m = 0.566
    mass_kg = 1.0
    max_tilt_rad = 0.35
    attitude_tau_s = 0.06
    yaw_tau_s = 0.15
    max_yaw_rate_rads = 1.5
    thrust_tau_s = 0.05
    max_thrust_frac = 1.8
    drag_per_s = 0.35
    vertical_drag_per_s = 0.8

    [world.drift]
    imbalance_tilt_sd_rad = 0.015
    turbulence_accel_sd_ms2 = 0.12
    turbulence_vertical_accel_sd_ms2 = 0.04
    turbulence_tau_s = 0.8

    [world.contact]
    perch_max_speed_ms = 0.6
    crash_speed_ms = 2.5
    floor_crash_speed_ms = 2.0
    ceiling_crash_speed_ms = 2.0
    restitution = 0.3
    friction = 0.3
    wall_thickness_m = 0.02
    release_gap_m = 0.01
    perch_rearm_m = 0.1

    [world.battery]
    capacity_j = 40000.0
    flying_w = 60.0
    perched_w = 0.8
    landed_w = 0.8
    forced_landing_thrust_frac = 0.9

    [world.ir]
    range_m = 7.0
    range_sd_m = 0.03
    range_sd_per_m = 0.02
    bearing_sd_rad = 0.02
    bearing_sd_per_m = 0.008
    elevation_sd_rad = 0.03
    overhead_cone_rad = 0.35
    overhead_dropout_p = 0.7

    [world.proximity]
    directions = 8
    max_range_m = 3.0
    sd_m = 0.02
    sd_frac = 0.02

    [world.scanner]
    rays = 32
    max_range_m = 8.0
    sd_m = 0.02

    [world.altimeter]
    sd_m = 0.01

    [agent]
    max_tilt_cmd_rad = 0.25
    max_yaw_cmd_rad = 0.5
    telemetry_every_ticks = 1
    failsafe_hold_s = 0.5

    [agent.velocity]
    kp = 0.2
    ti_s = 1000000000.0
    td_s = 0.0
    position_lowpass = 0.15
    velocity_lowpass = 0.25
    position_predict = true

    [agent.yaw]
    kp = 0.05
    kd = 0.0

    [agent.waypoint]
    kp = 0.2
    max_error_m = 1.0
    epsilon_m = 0.2
    loiter_min_s = 1.0
    loiter_max_s = 2.0
    rt_m = 0.3
    rt_filter = 0.3
    spacing_m = 3.0

    [agent.avoidance]
    kp = 0.05
    kd = 0.0
    max_r_m = 3.0

    [agent.altitude]
    kp = 0.6
    ki = 0.15
    kd = 0.5
    altitude_lowpass = 0.5
    climb_lowpass = 0.3
    integral_limit_ms = 1.0
    min_thrust_frac = 0.5
    max_thrust_frac = 1.5
    cruise_m = 1.0
    takeoff_clear_m = 0.4
    perch_climb_ms = 0.3
    perch_start_m = 1.0
    landing_sink_ms = 0.3

    [agent.navigation]
    request_every_ticks = 5
    request_ttl_ticks = 25
    hello_every_ticks = 25
    beacon_ttl_ticks = 150
    beta_max_age_ticks = 10
    lost_reference_s = 1.0
    switch_margin_m = 0.3
    overhead_max_elevation_rad = 1.0
    perch_ceiling_margin_m = 0.6
    beacon_height_lowpass_min = 0.02

    [agent.swarm]
    rh_max = 20
    launch_interval_s = 10.0
    first_launch_s = 1.0
    empty_threshold_m = 2.5
    min_empty_sector_rad = 0.7
    beacon_sector_rad = 1.5707963267948966
    beacon_sector_range_m = 5.0
    open_sector_rad = 1.5
    cardinal_clear_rad = 0.6
    beacon_spacing_m = 4.0
    min_spot_gap_m = 2.5
    wall_margin_m = 0.8
    range_window_ticks = 50
    hop_period_ticks = 10
    silent_neighbour_s = 3.0
    fwd_max = 60
    redeploy_after_s = 5.0
    leave_notice_s = 1.0

    [radio]
    max_payload_bytes = 10
    radio_range_m = 15.0
    radio_wall_factor = 0.5
    ir_range_m = 7.0
    latency_ticks = 1
    jitter_ticks = 0
    budget_pps = 500.0
    queue_packets = 8

    [radio.loss]
    model = "none"
    p = 0.0
    p_good_to_bad = 0.01
    p_bad_to_good = 0.3
    loss_good = 0.0
    loss_bad = 0.8
    distance_start_frac = 1.0

    [success]
    all_explorers_perched = true
    attach_point_m = [8.0, 0.0]
    attach_tolerance_m = 1.0
    coverage_radius_m = 3.0
    no_crash = true
  run.json: |
    {
      "run": "corridor",
      "scenario": "paper_corridor",
      "clock": "lockstep",
      "seed": 1,
      "created_unix_s": 1797140274.7569184
    }
---
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: only-routers-listen
  namespace: swarmbed
  labels:
    app.kubernetes.io/part-of: swarmbed
    swarmbed.io/run: corridor
spec:
  podSelector: {}
  policyTypes:
  - Ingress
  ingress: []
---
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: routers-listen
  namespace: swarmbed
  labels:
    app.kubernetes.io/part-of: swarmbed
    swarmbed.io/run: corridor
spec:
  podSelector:
    matchLabels:
      swarmbed.io/role: router
  policyTypes:
  - Ingress
  ingress:
  - from:
    - podSelector: {}
    ports:
    - protocol: TCP
      port: 7447
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: router
  namespace: swarmbed
  labels:
    app.kubernetes.io/part-of: swarmbed
    swarmbed.io/run: corridor
    swarmbed.io/role: router
    swarmbed.io/zone: '0'
spec:
  replicas: 1
  selector:
    matchLabels:
      swarmbed.io/role: router
      swarmbed.io/zone: '0'
  template:
    metadata:
      labels:
        app.kubernetes.io/part-of: swarmbed
        swarmbed.io/run: corridor
        swarmbed.io/role: router
        swarmbed.io/zone: '0'
    spec:
      nodeSelector:
        swarmbed.io/zone: '0'
      containers:
      - name: router
        image: swarmbed:0.1.0
        args:
        - router
        - --scenario
        - /etc/swarmbed/scenario.toml
        - --run
        - corridor
        - --credentials
        - /var/run/swarmbed/credentials.json
        - --listen
        - tcp/0.0.0.0:7447
        - --index
        - '0'
        env:
        - name: HOME
          value: /tmp
        - name: PYTHONUNBUFFERED
          value: '1'
        - name: RUST_LOG
          value: error
        securityContext:
          runAsNonRoot: true
          runAsUser: 10001
          runAsGroup: 10001
          readOnlyRootFilesystem: true
          allowPrivilegeEscalation: false
          capabilities:
            drop:
            - ALL
        volumeMounts:
        - name: tmp
          mountPath: /tmp
        - name: scenario
          mountPath: /etc/swarmbed
          readOnly: true
        - name: router-state
          mountPath: /var/run/swarmbed
        - name: credentials
          mountPath: /var/run/swarmbed/credentials.json
          subPath: credentials.json
          readOnly: true
        resources:
          requests:
            cpu: 50m
            memory: 96Mi
        ports:
        - name: zenoh
          containerPort: 7447
          protocol: TCP
        readinessProbe:
          tcpSocket:
            port: 7447
          periodSeconds: 1
      volumes:
      - name: tmp
        emptyDir: {}
      - name: scenario
        configMap:
          name: scenario
      - name: router-state
        emptyDir:
          medium: Memory
      - name: credentials
        secret:
          secretName: router-credentials
          defaultMode: 288
      securityContext:
        fsGroup: 10001
---
apiVersion: v1
kind: Service
metadata:
  name: router
  namespace: swarmbed
  labels:
    app.kubernetes.io/part-of: swarmbed
    swarmbed.io/run: corridor
    swarmbed.io/role: router
    swarmbed.io/zone: '0'
spec:
  selector:
    swarmbed.io/role: router
    swarmbed.io/zone: '0'
  ports:
  - name: zenoh
    port: 7447
    targetPort: 7447
    protocol: TCP
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: router-1
  namespace: swarmbed
  labels:
    app.kubernetes.io/part-of: swarmbed
    swarmbed.io/run: corridor
    swarmbed.io/role: router
    swarmbed.io/zone: '1'
spec:
  replicas: 1
  selector:
    matchLabels:
      swarmbed.io/role: router
      swarmbed.io/zone: '1'
  template:
    metadata:
      labels:
        app.kubernetes.io/part-of: swarmbed
        swarmbed.io/run: corridor
        swarmbed.io/role: router
        swarmbed.io/zone: '1'
    spec:
      nodeSelector:
        swarmbed.io/zone: '1'
      containers:
      - name: router
        image: swarmbed:0.1.0
        args:
        - router
        - --scenario
        - /etc/swarmbed/scenario.toml
        - --run
        - corridor
        - --credentials
        - /var/run/swarmbed/credentials.json
        - --listen
        - tcp/0.0.0.0:7447
        - --index
        - '1'
        - --connect
        - tcp/router:7447
        env:
        - name: HOME
          value: /tmp
        - name: PYTHONUNBUFFERED
          value: '1'
        - name: RUST_LOG
          value: error
        securityContext:
          runAsNonRoot: true
          runAsUser: 10001
          runAsGroup: 10001
          readOnlyRootFilesystem: true
          allowPrivilegeEscalation: false
          capabilities:
            drop:
            - ALL
        volumeMounts:
        - name: tmp
          mountPath: /tmp
        - name: scenario
          mountPath: /etc/swarmbed
          readOnly: true
        - name: router-state
          mountPath: /var/run/swarmbed
        - name: credentials
          mountPath: /var/run/swarmbed/credentials.json
          subPath: credentials.json
          readOnly: true
        resources:
          requests:
            cpu: 50m
            memory: 96Mi
        ports:
        - name: zenoh
          containerPort: 7447
          protocol: TCP
        readinessProbe:
          tcpSocket:
            port: 7447
          periodSeconds: 1
      volumes:
      - name: tmp
        emptyDir: {}
      - name: scenario
        configMap:
          name: scenario
      - name: router-state
        emptyDir:
          medium: Memory
      - name: credentials
        secret:
          secretName: router-credentials
          defaultMode: 288
      securityContext:
        fsGroup: 10001
---
apiVersion: v1
kind: Service
metadata:
  name: router-1
  namespace: swarmbed
  labels:
    app.kubernetes.io/part-of: swarmbed
    swarmbed.io/run: corridor
    swarmbed.io/role: router
    swarmbed.io/zone: '1'
spec:
  selector:
    swarmbed.io/role: router
    swarmbed.io/zone: '1'
  ports:
  - name: zenoh
    port: 7447
    targetPort: 7447
    protocol: TCP
---
apiVersion: v1
kind: Service
metadata:
  name: robots-z0
  namespace: swarmbed
  labels:
    app.kubernetes.io/part-of: swarmbed
    swarmbed.io/run: corridor
    swarmbed.io/role: robot
    swarmbed.io/zone: '0'
    swarmbed.io/set: robots-z0
spec:
  clusterIP: None
  selector:
    swarmbed.io/role: robot
    swarmbed.io/zone: '0'
    swarmbed.io/set: robots-z0
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: robots-z0
  namespace: swarmbed
  labels:
    app.kubernetes.io/part-of: swarmbed
    swarmbed.io/run: corridor
    swarmbed.io/role: robot
    swarmbed.io/zone: '0'
    swarmbed.io/set: robots-z0
spec:
  serviceName: robots-z0
  replicas: 2
  ordinals:
    start: 0
  podManagementPolicy: Parallel
  selector:
    matchLabels:
      swarmbed.io/role: robot
      swarmbed.io/zone: '0'
      swarmbed.io/set: robots-z0
  template:
    metadata:
      labels:
        app.kubernetes.io/part-of: swarmbed
        swarmbed.io/run: corridor
        swarmbed.io/role: robot
        swarmbed.io/zone: '0'
        swarmbed.io/set: robots-z0
    spec:
      nodeSelector:
        swarmbed.io/zone: '0'
      containers:
      - name: agent
        image: swarmbed:0.1.0
        args:
        - agent
        - --id
        - $(ROBOT_ID)
        - --scenario
        - /etc/swarmbed/scenario.toml
        - --run
        - corridor
        - --connect
        - tcp/router:7447
        - --secret
        - /etc/swarmbed/secrets/robot-$(ROBOT_ID).json
        env:
        - name: HOME
          value: /tmp
        - name: PYTHONUNBUFFERED
          value: '1'
        - name: RUST_LOG
          value: error
        - name: ROBOT_ID
          valueFrom:
            fieldRef:
              fieldPath: metadata.labels['apps.kubernetes.io/pod-index']
        securityContext:
          runAsNonRoot: true
          runAsUser: 10001
          runAsGroup: 10001
          readOnlyRootFilesystem: true
          allowPrivilegeEscalation: false
          capabilities:
            drop:
            - ALL
        volumeMounts:
        - name: tmp
          mountPath: /tmp
        - name: scenario
          mountPath: /etc/swarmbed
          readOnly: true
        - name: secret
          mountPath: /etc/swarmbed/secrets
          readOnly: true
        resources:
          requests:
            cpu: 50m
            memory: 96Mi
      volumes:
      - name: tmp
        emptyDir: {}
      - name: scenario
        configMap:
          name: scenario
      - name: secret
        secret:
          secretName: robots-z0
          defaultMode: 288
      securityContext:
        fsGroup: 10001
      terminationGracePeriodSeconds: 5
---
apiVersion: v1
kind: Service
metadata:
  name: robots-z1
  namespace: swarmbed
  labels:
    app.kubernetes.io/part-of: swarmbed
    swarmbed.io/run: corridor
    swarmbed.io/role: robot
    swarmbed.io/zone: '1'
    swarmbed.io/set: robots-z1
spec:
  clusterIP: None
  selector:
    swarmbed.io/role: robot
    swarmbed.io/zone: '1'
    swarmbed.io/set: robots-z1
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: robots-z1
  namespace: swarmbed
  labels:
    app.kubernetes.io/part-of: swarmbed
    swarmbed.io/run: corridor
    swarmbed.io/role: robot
    swarmbed.io/zone: '1'
    swarmbed.io/set: robots-z1
spec:
  serviceName: robots-z1
  replicas: 1
  ordinals:
    start: 2
  podManagementPolicy: Parallel
  selector:
    matchLabels:
      swarmbed.io/role: robot
      swarmbed.io/zone: '1'
      swarmbed.io/set: robots-z1
  template:
    metadata:
      labels:
        app.kubernetes.io/part-of: swarmbed
        swarmbed.io/run: corridor
        swarmbed.io/role: robot
        swarmbed.io/zone: '1'
        swarmbed.io/set: robots-z1
    spec:
      nodeSelector:
        swarmbed.io/zone: '1'
      containers:
      - name: agent
        image: swarmbed:0.1.0
        args:
        - agent
        - --id
        - $(ROBOT_ID)
        - --scenario
        - /etc/swarmbed/scenario.toml
        - --run
        - corridor
        - --connect
        - tcp/router-1:7447
        - --secret
        - /etc/swarmbed/secrets/robot-$(ROBOT_ID).json
        env:
        - name: HOME
          value: /tmp
        - name: PYTHONUNBUFFERED
          value: '1'
        - name: RUST_LOG
          value: error
        - name: ROBOT_ID
          valueFrom:
            fieldRef:
              fieldPath: metadata.labels['apps.kubernetes.io/pod-index']
        securityContext:
          runAsNonRoot: true
          runAsUser: 10001
          runAsGroup: 10001
          readOnlyRootFilesystem: true
          allowPrivilegeEscalation: false
          capabilities:
            drop:
            - ALL
        volumeMounts:
        - name: tmp
          mountPath: /tmp
        - name: scenario
          mountPath: /etc/swarmbed
          readOnly: true
        - name: secret
          mountPath: /etc/swarmbed/secrets
          readOnly: true
        resources:
          requests:
            cpu: 50m
            memory: 96Mi
      volumes:
      - name: tmp
        emptyDir: {}
      - name: scenario
        configMap:
          name: scenario
      - name: secret
        secret:
          secretName: robots-z1
          defaultMode: 288
      securityContext:
        fsGroup: 10001
      terminationGracePeriodSeconds: 5
---
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: run
  namespace: swarmbed
  labels:
    app.kubernetes.io/part-of: swarmbed
    swarmbed.io/run: corridor
spec:
  accessModes:
  - ReadWriteOnce
  resources:
    requests:
      storage: 2Gi
---
apiVersion: batch/v1
kind: Job
metadata:
  name: servers
  namespace: swarmbed
  labels:
    app.kubernetes.io/part-of: swarmbed
    swarmbed.io/run: corridor
    swarmbed.io/role: servers
    swarmbed.io/zone: '0'
spec:
  backoffLimit: 0
  template:
    metadata:
      labels:
        app.kubernetes.io/part-of: swarmbed
        swarmbed.io/run: corridor
        swarmbed.io/role: servers
        swarmbed.io/zone: '0'
    spec:
      restartPolicy: Never
      nodeSelector:
        swarmbed.io/zone: '0'
      containers:
      - name: recorder
        image: swarmbed:0.1.0
        args:
        - record
        - --scenario
        - /etc/swarmbed/scenario.toml
        - --run
        - corridor
        - --connect
        - tcp/router:7447
        - --secret
        - /etc/swarmbed/secrets/recorder.json
        - --out
        - /run
        env:
        - &id001
          name: HOME
          value: /tmp
        - &id002
          name: PYTHONUNBUFFERED
          value: '1'
        - &id003
          name: RUST_LOG
          value: error
        securityContext: &id004
          runAsNonRoot: true
          runAsUser: 10001
          runAsGroup: 10001
          readOnlyRootFilesystem: true
          allowPrivilegeEscalation: false
          capabilities:
            drop:
            - ALL
        volumeMounts:
        - name: tmp
          mountPath: /tmp
        - &id005
          name: scenario
          mountPath: /etc/swarmbed
          readOnly: true
        - &id006
          name: run
          mountPath: /run
        - name: recorder
          mountPath: /etc/swarmbed/secrets
          readOnly: true
        resources:
          requests:
            cpu: 50m
            memory: 96Mi
      - name: radio
        image: swarmbed:0.1.0
        args:
        - radio
        - --scenario
        - /etc/swarmbed/scenario.toml
        - --run
        - corridor
        - --connect
        - tcp/router:7447
        - --secret
        - /etc/swarmbed/secrets/radio.json
        - --out
        - /run
        env:
        - *id001
        - *id002
        - *id003
        securityContext: *id004
        volumeMounts:
        - name: tmp
          mountPath: /tmp
        - *id005
        - *id006
        - name: radio
          mountPath: /etc/swarmbed/secrets
          readOnly: true
        resources:
          requests:
            cpu: 50m
            memory: 96Mi
      - name: world
        image: swarmbed:0.1.0
        args:
        - world
        - --scenario
        - /etc/swarmbed/scenario.toml
        - --run
        - corridor
        - --connect
        - tcp/router:7447
        - --secret
        - /etc/swarmbed/secrets/world.json
        - --out
        - /run
        env:
        - *id001
        - *id002
        - *id003
        securityContext: *id004
        volumeMounts:
        - name: tmp
          mountPath: /tmp
        - *id005
        - *id006
        - name: world
          mountPath: /etc/swarmbed/secrets
          readOnly: true
        resources:
          requests:
            cpu: 50m
            memory: 96Mi
      volumes:
      - name: tmp
        emptyDir: {}
      - name: scenario
        configMap:
          name: scenario
      - name: run
        persistentVolumeClaim:
          claimName: run
      - name: world
        secret:
          secretName: world
          defaultMode: 288
      - name: radio
        secret:
          secretName: radio
          defaultMode: 288
      - name: recorder
        secret:
          secretName: recorder
          defaultMode: 288
      securityContext:
        fsGroup: 10001
