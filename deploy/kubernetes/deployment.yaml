# cmd-planner: stateless planning service. Each replica runs one solver worker per
# requested core (--workers 2 with cpu: "2"); scale with replicas behind the Service.
# Sizing from tests/bench/bench_http.py (docs/service.md): a narrow-gap plan takes about
# 38 ms of one core (about 26 plans/s per worker), plus about 4 ms of HTTP overhead, so a
# 2-core replica serves roughly 40 to 50 such plans/s. hpa.yaml adds replicas beyond that
# (so this Deployment sets no replica count of its own: the autoscaler owns it).
# Robots beyond the built-in one come from the ConfigMap of robots-configmap.yaml, mounted
# read-only at /robots and named in CMD_PLANNER_ROBOTS (or by --robot in args).
apiVersion: apps/v1
kind: Deployment
metadata:
  name: cmd-planner
  labels:
    app.kubernetes.io/name: cmd-planner
spec:
  selector:
    matchLabels:
      app.kubernetes.io/name: cmd-planner
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxUnavailable: 0
      maxSurge: 1
  template:
    metadata:
      labels:
        app.kubernetes.io/name: cmd-planner
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "8000"
        prometheus.io/path: /metrics
    spec:
      terminationGracePeriodSeconds: 30   # > --drain-timeout, so in-flight plans finish
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: cmd-planner
          image: cmd-planner:0.1.0
          imagePullPolicy: IfNotPresent
          # The image's entrypoint is `cmd-planner serve --host 0.0.0.0`; these are its options.
          args: ["--port", "8000", "--workers", "2", "--viser-port", "0", "--drain-timeout", "20"]
          env:
            - name: CMD_PLANNER_ROBOTS      # params files, ":"-separated
              value: /robots/mini_cmd/mini_cmd.params.json
          ports:
            - name: http
              containerPort: 8000
          resources:
            requests:
              cpu: "2"          # one solver worker per requested core
              memory: 1Gi
            limits:
              memory: 2Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: tmp
              mountPath: /tmp
            - name: robots
              mountPath: /robots
              readOnly: true
          startupProbe:
            httpGet: {path: /readyz, port: http}
            periodSeconds: 2
            failureThreshold: 60
          readinessProbe:
            httpGet: {path: /readyz, port: http}
            periodSeconds: 5
            timeoutSeconds: 2
            failureThreshold: 2
          livenessProbe:
            httpGet: {path: /healthz, port: http}
            periodSeconds: 10
            timeoutSeconds: 3
            failureThreshold: 3
      volumes:
        - name: tmp
          emptyDir: {}
        - name: robots
          configMap:
            name: cmd-planner-robots
            # make_robots_configmap.py --items: each key back to its path in the robot's folder
            items:
              - {key: mini_cmd.params.json, path: mini_cmd/mini_cmd.params.json}
              - {key: mini_cmd.urdf, path: mini_cmd/mini_cmd.urdf}
              - {key: meshes__axle.stl, path: mini_cmd/meshes/axle.stl}
              - {key: meshes__battery_front.obj, path: mini_cmd/meshes/battery_front.obj}
              - {key: meshes__battery_rear.obj, path: mini_cmd/meshes/battery_rear.obj}
              - {key: meshes__chassis.stl, path: mini_cmd/meshes/chassis.stl}
              - {key: meshes__head.stl, path: mini_cmd/meshes/head.stl}
              - {key: meshes__mast.stl, path: mini_cmd/meshes/mast.stl}
              - {key: meshes__wheel.obj, path: mini_cmd/meshes/wheel.obj}
