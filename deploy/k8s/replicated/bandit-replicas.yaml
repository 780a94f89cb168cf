# bandit-server replicas on the replicated log (issue 12; server/replicated/README.md): every
# replica consumes the whole JetStream stream into its own RocksDB (its own PVC), so they hold the
# same posteriors and any replica answers any call (a reward may go to another replica than its
# decision). Replicas add availability and read capacity, not write capacity (deploy/README.md,
# "Replicated"). A new or long-dead replica is seeded from the newest checkpoint on the shared
# checkpoint volume (init container) and reads the stream from that checkpoint's cursor.
#
# What must match across replicas: the same image (digest, not tag: the same binary gives
# bit-identical doubles; another -march / compiler can round differently and the replicas would
# drift apart), the same replicated_log section (stream, cluster), and the same learner-visible
# config (regret_reservoir, regret_recent_window, decision_log_retention_s).
apiVersion: v1
kind: ConfigMap
metadata:
  name: bandit-replica-config
  labels:
    app.kubernetes.io/name: bandit-replica
data:
  server.textproto: |
    # proto-file: proto/bandit/server/v1/server_config.proto
    # proto-message: bandit.server.v1.ServerConfig
    # A replica of the replicated configuration. Fields not set here: see deploy/server.textproto.
    listen_address: "0.0.0.0:50051"
    # Plaintext, no tokens: only behind a network that authenticates callers. Set tokens_file
    # (a Secret) and delete this line otherwise (deploy/README.md, "Security").
    allow_insecure: true
    # Inside the replica's own volume (mounted at /var/lib/bandit); a subdirectory so the seeding
    # init container can put a whole checkpoint in place with one rename.
    data_dir: "/var/lib/bandit/data"
    metrics_address: "0.0.0.0:9090"
    # CreateCheckpoint writes only under this: the shared checkpoint volume, the same path in every
    # replica and in the checkpoint CronJob. Another file system than data_dir, so the SST files are
    # copied (a backup off the replica's disk), not hard-linked.
    checkpoint_root: "/var/lib/bandit-checkpoints"
    # The log every replica consumes (ServerConfig.replicated_log, server/replicated/README.md):
    # the cluster's client URLs and the stream; a server built without libnats refuses it at start.
    replicated_log {
      nats_urls: "nats://bandit-nats-0.bandit-nats-headless:4222"
      nats_urls: "nats://bandit-nats-1.bandit-nats-headless:4222"
      nats_urls: "nats://bandit-nats-2.bandit-nats-headless:4222"
      stream: "BANDIT_EVENTS"
      # Retention of the stream (0 / unset: none; the same on every replica, checked at start).
      # A replica whose position it removed stays NOT_SERVING until restored from a checkpoint,
      # so keep it well above the checkpoint CronJob's interval (hourly, checkpoints.yaml) plus
      # the time to copy one: 2 days here.
      stream_max_age_s: 172800
    }
    # Identical on every replica (they enter the regret samples and the decision log).
    regret_reservoir: 4096
    regret_recent_window: 1000
    decision_log_retention_s: 604800
    shutdown_grace_ms: 10000
---
# The client-facing Service: any ready replica answers any call.
apiVersion: v1
kind: Service
metadata:
  name: bandit-replica
  labels:
    app.kubernetes.io/name: bandit-replica
  annotations:
    prometheus.io/scrape: "true"
    prometheus.io/port: "9090"
    prometheus.io/path: /metrics
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: bandit-replica
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      appProtocol: grpc
    - name: metrics
      port: 9090
      targetPort: metrics
      appProtocol: http
---
# Headless Service of the StatefulSet: bandit-replica-N.bandit-replica-headless, to reach one
# replica (a checkpoint by hand, per-replica debugging). gRPC clients balancing over the
# replicas themselves can resolve dns:///bandit-replica-headless:50051 with round_robin; through
# the ClusterIP Service above, one HTTP/2 connection sticks to one replica.
apiVersion: v1
kind: Service
metadata:
  name: bandit-replica-headless
  labels:
    app.kubernetes.io/name: bandit-replica
spec:
  clusterIP: None
  publishNotReadyAddresses: true
  selector:
    app.kubernetes.io/name: bandit-replica
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
    - name: metrics
      port: 9090
      targetPort: metrics
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: bandit-replica
  labels:
    app.kubernetes.io/name: bandit-replica
    app.kubernetes.io/component: server
spec:
  replicas: 3
  serviceName: bandit-replica-headless
  # Replicas do not depend on each other (each reads the stream), so no ordered start.
  podManagementPolicy: Parallel
  updateStrategy:
    type: RollingUpdate
  selector:
    matchLabels:
      app.kubernetes.io/name: bandit-replica
  template:
    metadata:
      labels:
        app.kubernetes.io/name: bandit-replica
        app.kubernetes.io/component: server
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9090"
        prometheus.io/path: /metrics
    spec:
      # As deploy/k8s/statefulset.yaml: above shutdown_grace_ms plus the learner's drain.
      terminationGracePeriodSeconds: 30
      automountServiceAccountToken: false
      enableServiceLinks: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001 # the "bandit" user of deploy/Dockerfile
        runAsGroup: 10001
        fsGroup: 10001
        fsGroupChangePolicy: OnRootMismatch
        seccompProfile:
          type: RuntimeDefault
      affinity:
        podAntiAffinity:
          # Preferred, not required: on a small cluster two replicas may share a machine (the log's
          # durability is NATS's, not theirs); spread when possible.
          preferredDuringSchedulingIgnoredDuringExecution:
            - weight: 100
              podAffinityTerm:
                labelSelector:
                  matchLabels:
                    app.kubernetes.io/name: bandit-replica
                topologyKey: kubernetes.io/hostname
      initContainers:
        # An empty volume (a new replica, or one whose volume was replaced) is seeded from the
        # newest checkpoint; a replica with a database keeps it. deploy/README.md, "Replicated".
        - name: seed-from-checkpoint
          image: bandit-server:latest # the same image as the server below
          imagePullPolicy: IfNotPresent
          command: ["/bin/bash", "/opt/bandit/seed-from-checkpoint.sh"]
          env:
            - name: DATA_DIR
              value: /var/lib/bandit/data
            - name: CHECKPOINT_ROOT
              value: /var/lib/bandit-checkpoints
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: data
              mountPath: /var/lib/bandit
            - name: checkpoints
              mountPath: /var/lib/bandit-checkpoints
              readOnly: true
            - name: scripts
              mountPath: /opt/bandit
              readOnly: true
      containers:
        - name: bandit-server
          image: bandit-server:latest # replace with your registry/image@sha256:... (same everywhere)
          imagePullPolicy: IfNotPresent
          args:
            - --config=/etc/bandit/server.textproto
            # - --tokens_file=/etc/bandit/tokens/tokens   # see deploy/k8s/statefulset.yaml
          ports:
            - name: grpc
              containerPort: 50051
            - name: metrics
              containerPort: 9090
          # The port is bound once RocksDB is open and state restored. Readiness uses the
          # BanditService health, which is NOT_SERVING while the replica has no log connection or
          # lags the stream by more than max_learner_lag (a seeded replica catching up).
          startupProbe:
            grpc:
              port: 50051
            periodSeconds: 5
            failureThreshold: 60
          readinessProbe:
            grpc:
              port: 50051
              service: bandit.v1.BanditService
            periodSeconds: 5
            timeoutSeconds: 2
            failureThreshold: 3
          livenessProbe:
            grpc:
              port: 50051
            periodSeconds: 10
            timeoutSeconds: 5
            failureThreshold: 6
          resources:
            requests:
              cpu: "1"
              memory: 1Gi
            limits:
              memory: 2Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: data
              mountPath: /var/lib/bandit
            - name: checkpoints
              mountPath: /var/lib/bandit-checkpoints
            - name: config
              mountPath: /etc/bandit
              readOnly: true
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: config
          configMap:
            name: bandit-replica-config
        - name: scripts
          configMap:
            name: bandit-checkpoint-scripts
        - name: checkpoints
          persistentVolumeClaim:
            claimName: bandit-checkpoints
        - name: tmp
          emptyDir:
            sizeLimit: 64Mi
  persistentVolumeClaimRetentionPolicy:
    whenDeleted: Retain
    whenScaled: Retain
  volumeClaimTemplates:
    - metadata:
        name: data
        labels:
          app.kubernetes.io/name: bandit-replica
      spec:
        accessModes: ["ReadWriteOnce"]
        resources:
          requests:
            storage: 20Gi
---
# Rolling updates and drains take one replica at a time; the others keep serving.
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: bandit-replica
  labels:
    app.kubernetes.io/name: bandit-replica
spec:
  maxUnavailable: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: bandit-replica
