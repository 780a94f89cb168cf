# The 3-node NATS JetStream cluster holding the replicated event log (stream BANDIT_EVENTS, R=3,
# created by the first bandit-server replica). Same settings as deploy/nats/nats-*.conf; the
# node name comes from the pod name. Quorum is 2 of 3: the PodDisruptionBudget allows one node
# down at a time, and the anti-affinity puts each node on its own machine.
apiVersion: v1
kind: ConfigMap
metadata:
  name: bandit-nats-config
  labels:
    app.kubernetes.io/name: bandit-nats
data:
  nats.conf: |
    # $POD_NAME is bandit-nats-0..2 (the StatefulSet's pod names, set from the downward API).
    server_name: $POD_NAME
    listen: 0.0.0.0:4222
    # Monitoring: /healthz (JetStream current), /jsz (meta and stream leaders), /varz.
    http: 0.0.0.0:8222
    # For the lame-duck preStop hook below.
    pid_file: "/var/run/nats/nats.pid"

    jetstream {
      store_dir: "/data/jetstream"
      # Below the PVC's 64Gi, leaving room for the file store's own overhead.
      max_file_store: 56GB
      max_memory_store: 1GB
    }

    cluster {
      name: bandit
      listen: 0.0.0.0:6222
      # Every node lists every node (its own entry is ignored); the headless Service publishes
      # the names before the pods are ready, so the routes form at first start.
      routes: [
        nats-route://bandit-nats-0.bandit-nats-headless:6222
        nats-route://bandit-nats-1.bandit-nats-headless:6222
        nats-route://bandit-nats-2.bandit-nats-headless:6222
      ]
    }

    # Lame-duck mode (preStop): clients are told to move before the node stops.
    lame_duck_duration: "30s"
    lame_duck_grace_period: "10s"
---
# Headless Service: stable names bandit-nats-N.bandit-nats-headless for routes and for the
# replicas' nats_urls.
apiVersion: v1
kind: Service
metadata:
  name: bandit-nats-headless
  labels:
    app.kubernetes.io/name: bandit-nats
spec:
  clusterIP: None
  # The cluster routes need the peers' names before any node is ready (a node is ready only once
  # JetStream has a meta leader, which needs the routes).
  publishNotReadyAddresses: true
  selector:
    app.kubernetes.io/name: bandit-nats
  ports:
    - name: client
      port: 4222
      targetPort: client
    - name: cluster
      port: 6222
      targetPort: cluster
    - name: monitor
      port: 8222
      targetPort: monitor
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: bandit-nats
  labels:
    app.kubernetes.io/name: bandit-nats
spec:
  replicas: 3
  serviceName: bandit-nats-headless
  # All three at once: a single node cannot elect a meta leader, so ordered start would wait on
  # node 0's readiness forever.
  podManagementPolicy: Parallel
  updateStrategy:
    type: RollingUpdate
  selector:
    matchLabels:
      app.kubernetes.io/name: bandit-nats
  template:
    metadata:
      labels:
        app.kubernetes.io/name: bandit-nats
    spec:
      # Lame duck (30 s) + grace (10 s) + the Raft log flush.
      terminationGracePeriodSeconds: 60
      automountServiceAccountToken: false
      enableServiceLinks: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 1000
        runAsGroup: 1000
        fsGroup: 1000
        fsGroupChangePolicy: OnRootMismatch
        seccompProfile:
          type: RuntimeDefault
      affinity:
        podAntiAffinity:
          # One node per machine, or losing a machine can lose the quorum.
          requiredDuringSchedulingIgnoredDuringExecution:
            - labelSelector:
                matchLabels:
                  app.kubernetes.io/name: bandit-nats
              topologyKey: kubernetes.io/hostname
      # Also spread over zones where there are any.
      topologySpreadConstraints:
        - maxSkew: 1
          topologyKey: topology.kubernetes.io/zone
          whenUnsatisfiable: ScheduleAnyway
          labelSelector:
            matchLabels:
              app.kubernetes.io/name: bandit-nats
      containers:
        - name: nats
          # The replicated log is built and tested against nats-server 2.9.10 (Debian 12); pin a
          # 2.9.x (or a tested later) release by digest in production.
          image: nats:2.9-alpine
          imagePullPolicy: IfNotPresent
          args: ["--config", "/etc/nats/nats.conf"]
          env:
            - name: POD_NAME
              valueFrom:
                fieldRef:
                  fieldPath: metadata.name
          ports:
            - name: client
              containerPort: 4222
            - name: cluster
              containerPort: 6222
            - name: monitor
              containerPort: 8222
          # /healthz answers 200 once this node's JetStream is current (meta leader known, its
          # streams caught up): ready for clients. Startup allows 5 minutes for a catch-up.
          startupProbe:
            httpGet:
              path: /healthz
              port: monitor
            periodSeconds: 5
            failureThreshold: 60
          readinessProbe:
            httpGet:
              path: /healthz
              port: monitor
            periodSeconds: 10
            timeoutSeconds: 3
            failureThreshold: 3
          # Liveness only asks whether the process answers: a node that lost its peers is not
          # restarted for it (a restart would not bring them back).
          livenessProbe:
            httpGet:
              path: /varz
              port: monitor
            periodSeconds: 30
            timeoutSeconds: 5
            failureThreshold: 4
          lifecycle:
            preStop:
              exec:
                command: ["nats-server", "--signal", "ldm=/var/run/nats/nats.pid"]
          resources:
            requests:
              cpu: "1"
              memory: 2Gi
            limits:
              memory: 4Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: data
              mountPath: /data
            - name: config
              mountPath: /etc/nats
              readOnly: true
            - name: pid
              mountPath: /var/run/nats
      volumes:
        - name: config
          configMap:
            name: bandit-nats-config
        - name: pid
          emptyDir:
            sizeLimit: 1Mi
  persistentVolumeClaimRetentionPolicy:
    whenDeleted: Retain
    whenScaled: Retain
  volumeClaimTemplates:
    - metadata:
        name: data
        labels:
          app.kubernetes.io/name: bandit-nats
      spec:
        accessModes: ["ReadWriteOnce"]
        # storageClassName: fast-ssd  # each node its own disk; the stream's writes are fsync'd
        resources:
          requests:
            storage: 64Gi
---
# Voluntary disruptions (drains, upgrades) take at most one node: 2 of 3 keep the quorum.
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: bandit-nats
  labels:
    app.kubernetes.io/name: bandit-nats
spec:
  minAvailable: 2
  selector:
    matchLabels:
      app.kubernetes.io/name: bandit-nats
