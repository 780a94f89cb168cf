# bandit-server as a one-replica StatefulSet. The state is a RocksDB directory on the pod's own
# PersistentVolume; RocksDB locks it, so there is exactly one writer per volume. Do not raise
# replicas expecting a shared store: each replica would get its own empty volume and its own,
# independent models (see deploy/README.md, "Scaling").
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: bandit-server
  labels:
    app.kubernetes.io/name: bandit-server
    app.kubernetes.io/component: server
spec:
  replicas: 1
  serviceName: bandit-server-headless
  # Parallel: with one replica, no reason to wait on ordinal ordering.
  podManagementPolicy: Parallel
  updateStrategy:
    type: RollingUpdate
  selector:
    matchLabels:
      app.kubernetes.io/name: bandit-server
  template:
    metadata:
      labels:
        app.kubernetes.io/name: bandit-server
        app.kubernetes.io/component: server
      annotations:
        # Pod-level scrape annotations, for Prometheus setups that discover pods.
        prometheus.io/scrape: "true"
        prometheus.io/port: "9090"
        prometheus.io/path: /metrics
    spec:
      # SIGTERM -> health NOT_SERVING and new calls UNAVAILABLE -> calls in flight get
      # shutdown_grace_ms (10 s) -> learner drains its backlog -> exit 0. The 30 s here must
      # exceed that grace plus the drain; after it the kubelet sends SIGKILL, and acknowledged
      # writes are still in the WAL, so a kill costs only the replay of the backlog, not data.
      terminationGracePeriodSeconds: 30
      automountServiceAccountToken: false
      enableServiceLinks: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001 # the "bandit" user of deploy/Dockerfile
        runAsGroup: 10001
        fsGroup: 10001 # makes the volume writable by that group
        fsGroupChangePolicy: OnRootMismatch
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: bandit-server
          image: bandit-server:latest # replace with your registry/image:tag
          imagePullPolicy: IfNotPresent
          args:
            - --config=/etc/bandit/server.textproto
            # Bearer-token roles (deploy/README.md, "Security"): create the secret, then uncomment
            # this line and the "tokens" volume and volumeMount below:
            #   kubectl create secret generic bandit-tokens --from-file=tokens=./tokens
            # (./tokens: "serve <token>" / "admin <token>" lines). The gRPC probes stay working:
            # health needs no token.
            # - --tokens_file=/etc/bandit/tokens/tokens
          ports:
            - name: grpc
              containerPort: 50051
              protocol: TCP
            - name: metrics
              containerPort: 9090
              protocol: TCP
          # Native gRPC probes (Kubernetes >= 1.24 beta, GA in 1.27) against grpc.health.v1.Health.
          # The server binds its port only after RocksDB is open and state restored, so the
          # startup probe allows up to 5 minutes for a large restore before liveness applies.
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
            # Memory: arm_cache_capacity x ~16*d*d bytes (d = feature dimension), plus a 64 MiB
            # RocksDB block cache and memtables. Sized here for d ~ 16 with the default
            # 100000-arm cache; adjust together with arm_cache_capacity.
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
            - name: config
              mountPath: /etc/bandit
              readOnly: true
            - name: tmp
              mountPath: /tmp
            # - name: tokens
            #   mountPath: /etc/bandit/tokens
            #   readOnly: true
      volumes:
        - name: config
          configMap:
            name: bandit-server-config
        - name: tmp
          emptyDir:
            sizeLimit: 64Mi
        # - name: tokens
        #   secret:
        #     secretName: bandit-tokens
        #     defaultMode: 0400
  # Kept when the StatefulSet is deleted or scaled down, so the models are not lost by accident.
  persistentVolumeClaimRetentionPolicy:
    whenDeleted: Retain
    whenScaled: Retain
  volumeClaimTemplates:
    - metadata:
        name: data
        labels:
          app.kubernetes.io/name: bandit-server
      spec:
        accessModes: ["ReadWriteOnce"]
        # storageClassName: fast-ssd  # an SSD class: RocksDB compaction and the WAL are I/O-bound
        resources:
          requests:
            storage: 20Gi
