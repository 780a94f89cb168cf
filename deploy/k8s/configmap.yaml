# The server configuration, mounted at /etc/bandit/server.textproto.
# The data below is deploy/server.textproto verbatim; keep the two identical (README.md shows a check).
# The pods do not restart when this changes: `kubectl rollout restart statefulset/bandit-server`.
apiVersion: v1
kind: ConfigMap
metadata:
  name: bandit-server-config
  labels:
    app.kubernetes.io/name: bandit-server
data:
  server.textproto: |
    # proto-file: proto/bandit/server/v1/server_config.proto
    # proto-message: bandit.server.v1.ServerConfig
    #
    # Example production configuration of bandit-server (protobuf TEXT format).
    # Use: bandit-server --config=/etc/bandit/server.textproto
    #
    # Every field is optional: an unset field (0 / empty) takes the default named in its comment,
    # and a flag given on the command line (--data_dir, --listen_address, --port, --metrics_address,
    # --expiry_interval_ms, --max_learner_lag, --api_tokens, --tokens_file, --tls_cert, --tls_key,
    # --tls_client_ca, --allow_insecure, --sync_writes) overrides the file.
    # The values below are the defaults except where a comment says why they differ.
    # The same text is embedded in deploy/k8s/configmap.yaml; keep the two identical.

    # gRPC listen address, host:port. Default "127.0.0.1:50051". All interfaces here, because in a
    # container or behind a load balancer the clients are not on loopback. A non-loopback address
    # needs TLS (tls_cert/tls_key), tokens (tokens_file) or allow_insecure below, else the server
    # refuses to start.
    listen_address: "0.0.0.0:50051"

    # Plaintext and no tokens on all interfaces, on purpose: this example must start as it is (the
    # Docker quick start, deploy/smoke_test.sh, the Kubernetes gRPC probes, which speak plaintext),
    # and anyone who reaches the port can then create, delete and import models. Keep it only where
    # the network does that job (a private network, a service mesh terminating mTLS). Otherwise set
    # tokens_file (from a secret: --tokens_file=/etc/bandit/tokens/tokens in deploy/k8s) and/or TLS,
    # and delete this line: see deploy/README.md, "Security". Default false.
    allow_insecure: true

    # RocksDB directory, the server's only state. Default "./data". Exactly one server may use it:
    # RocksDB locks the directory, so give every replica its own volume.
    data_dir: "/var/lib/bandit"

    # fsync the RocksDB WAL before acknowledging each write. Default false.
    #   false: an acknowledged Reward/Choose survives a crash or kill of the process (the WAL write
    #          is in the OS page cache), but a kernel panic, VM or host failure or power loss loses
    #          the writes the kernel had not yet written back: with Linux's defaults
    #          (vm.dirty_expire_centisecs=3000, vm.dirty_writeback_centisecs=500) up to ~30-35 s.
    #          No fsync on the write path, so far higher write throughput and lower latency.
    #   true:  an acknowledged write survives power loss too, at the cost of one fsync per write
    #          (write latency becomes disk-flush latency; throughput drops accordingly).
    # A lost reward only means a posterior learned from slightly fewer events, so false is the
    # usual choice; set true if every acknowledged event must be durable.
    sync_writes: false

    # Arms whose posterior is kept in memory (LRU hot-arm cache); misses are read from RocksDB.
    # Default 100000. Must be >= 16. Memory per cached arm of a linear model with feature
    # dimension d is about 16*d*d bytes (two d x d double matrices): d=16 -> 4 KiB, so 100000
    # arms -> ~400 MiB; d=32 -> ~1.6 GiB. Size this against the container's memory limit.
    arm_cache_capacity: 100000

    # Events logged but not yet applied by the learner before Choose and Reward answer
    # RESOURCE_EXHAUSTED (back-pressure instead of unbounded memory and staleness). Default 200000.
    # Also bounds the work a graceful shutdown must drain before exiting.
    max_learner_lag: 200000

    # Events the learner applies in one RocksDB WriteBatch. Default 512, range [1, 100000].
    # Larger batches amortise the write cost; smaller ones publish posterior updates sooner.
    learner_batch_size: 512

    # Period of the scan that finalises decisions whose reward window has expired, in ms.
    # Default 100. Must be >= 1.
    expiry_interval_ms: 100

    # How long finalised decisions stay in the decision log (for export, replay and audit), in
    # seconds. Default 604800 (7 days). Disk use grows linearly with this times the decision rate.
    decision_log_retention_s: 604800

    # host:port of the plain-HTTP metrics endpoint (prometheus-cpp; GET /metrics: Prometheus text,
    # GET /healthz: 200). Default "" = disabled. All interfaces here because in a container the
    # scraper and the Docker/k8s checks reach it through the pod or container address; it serves
    # counters only, no model data. On a plain host the systemd unit overrides it with
    # --metrics_address=127.0.0.1:9090. (metrics_port: N is a deprecated shorthand for
    # "127.0.0.1:N".)
    metrics_address: "0.0.0.0:9090"

    # Decisions kept per model for regret re-scoring: a uniform reservoir sample, and a window of
    # the most recent ones. Defaults 4096 and 1000, each in [1, 1000000].
    regret_reservoir: 4096
    regret_recent_window: 1000

    # Bearer tokens with roles: a file of "ROLE TOKEN" lines (serve: Choose, Reward, RewardStream,
    # Activate, GetRegret, GetArm; admin: everything). With it every BanditService RPC must send
    # "authorization: Bearer <token>"; health and reflection stay open. Default none = no
    # authentication. Keep the file out of this ConfigMap and readable by the server only (a k8s
    # Secret, a systemd credential). Several lines of one role allow a rotation.
    # tokens_file: "/etc/bandit/tokens/tokens"
    # The older form, each an admin token (still accepted): api_tokens: "a-long-random-token"

    # TLS for gRPC: PEM certificate chain and key; with tls_client_ca also mutual TLS (clients must
    # present a certificate signed by that CA). Default none = plaintext. Unreadable or invalid
    # files stop the server at start with a message naming the field.
    # tls_cert: "/etc/bandit/tls/tls.crt"
    # tls_key: "/etc/bandit/tls/tls.key"
    # tls_client_ca: "/etc/bandit/tls/ca.crt"

    # ---- Overload and shutdown (README "Overload and shutdown"). Defaults shown.
    # Calls in flight per RPC class, from admission until the answer is written; a call past its
    # limit is answered RESOURCE_EXHAUSTED naming the field, having done nothing (retry with
    # backoff). Each must be >= 1. Choose / Reward+Activate / open RewardStreams / everything else.
    max_inflight_choose: 64
    max_inflight_rewards: 64
    max_reward_streams: 64
    max_inflight_other: 64
    # HTTP/2 streams one client connection may have open; beyond, the client waits on its side.
    max_concurrent_streams: 1000
    # Memory gRPC's transport may use for its buffers (a gRPC ResourceQuota), in MiB; >= 16.
    rpc_memory_limit_mb: 1024
    # SIGTERM: health NOT_SERVING and new calls UNAVAILABLE at once, then calls in flight (open
    # RewardStreams included) get this long to finish before they are cancelled; then the learner
    # applies its backlog and the process exits 0. Milliseconds, in [1, 3600000]. Keep the
    # supervisor's kill timeout above it plus the backlog's apply time (deploy/k8s
    # terminationGracePeriodSeconds: 30, deploy/systemd TimeoutStopSec=30).
    shutdown_grace_ms: 10000
    # Memory of RocksDB's memtables, all column families together, in MiB (>= 8); past it the
    # largest is flushed. Bounds the server's RSS with arm_cache_capacity, the 64 MiB block cache and
    # rpc_memory_limit_mb.
    memtable_budget_mb: 128
    # RocksDB's block cache (uncompressed SST blocks), in MiB, in [8, 1048576]. With
    # arm_cache_capacity and memtable_budget_mb it bounds the server's memory beyond gRPC's.
    block_cache_mb: 64
    # Threads that run Choose, Reward, Activate and RewardStream, which wait for a commit (gRPC's
    # callback API has about one thread per core); in [0, 1024], 0 runs them on gRPC's threads.
    blocking_workers: 16
    # The learner waits up to this long to gather a batch once an event is visible; in
    # [0, 1000000] microseconds. Bounds what it adds to learner lag.
    learner_batch_delay_us: 2000
    # Admission by queueing delay (server/admission.h): with at least admission_delay_floor Choose
    # (resp. Reward/Activate) calls in flight, a new one is refused RESOURCE_EXHAUSTED when the calls
    # in flight would wait longer than this target at the measured capacity, so admitted calls keep
    # a bounded latency in a burst. Microseconds, in [0, 10000000]; 0 leaves only max_inflight_*.
    admission_delay_target_us: 20000
    # Calls of a class in flight below which the delay rule never refuses (sequential clients are
    # never shed by it); in [1, 1000000].
    admission_delay_floor: 8
    # Absolute directory the admin CreateCheckpoint RPC may write checkpoints into (strictly
    # inside it; on the data directory's file system SSTs are hard links). Unset: checkpoints off.
    # checkpoint_root: "/var/lib/bandit-checkpoints"
