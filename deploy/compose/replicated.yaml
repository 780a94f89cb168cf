# The replicated configuration on one machine: a 3-node NATS JetStream cluster (deploy/nats/
# nats-*.conf: host names nats-1..3 are these services) and three bandit-server replicas, each
# with its own volume, all with one shared checkpoints volume. For trying it out and for tests of
# failover by hand; one machine is one failure domain, so this is not high availability.
#
#   docker build -f deploy/Dockerfile -t bandit-server .        # from the repository root
#   docker compose -f deploy/compose/replicated.yaml up -d
#   banditctl models list --server=127.0.0.1:50051              # replicas: 50051, 50052, 50053
#   docker compose -f deploy/compose/replicated.yaml run --rm checkpoint   # take a checkpoint
#
# A replica whose volume is empty starts from the newest checkpoint (seed-from-checkpoint.sh);
# deploy/README.md, "Replicated", shows replacing one.
name: bandit-replicated

x-nats: &nats
  # Built and tested against nats-server 2.9.10 (Debian 12); pin a 2.9.x release in earnest.
  image: nats:2.9-alpine
  command: ["--config", "/etc/nats/nats.conf"]
  restart: unless-stopped
  stop_grace_period: 45s # lame_duck_duration 30s
  healthcheck:
    # 200 once this node's JetStream is current (the cluster has a meta leader).
    test: ["CMD", "wget", "-q", "-O", "/dev/null", "http://127.0.0.1:8222/healthz"]
    interval: 5s
    timeout: 3s
    retries: 30

x-replica: &replica
  image: bandit-server
  # Seeds an empty data directory from the newest checkpoint, then execs the server.
  entrypoint: ["/bin/bash", "/opt/bandit/seed-from-checkpoint.sh", "/usr/local/bin/bandit-server"]
  command: ["--config=/etc/bandit/server.textproto"]
  environment:
    DATA_DIR: /var/lib/bandit/data
    CHECKPOINT_ROOT: /var/lib/bandit/checkpoints
  restart: unless-stopped
  stop_grace_period: 30s # shutdown_grace_ms (10 s) + the learner's drain
  depends_on:
    volume-init:
      condition: service_completed_successfully
    nats-1:
      condition: service_healthy
    nats-2:
      condition: service_healthy
    nats-3:
      condition: service_healthy

services:
  nats-1:
    <<: *nats
    hostname: nats-1
    volumes:
      - ../nats/nats-1.conf:/etc/nats/nats.conf:ro
      - nats-1:/var/lib/nats
  nats-2:
    <<: *nats
    hostname: nats-2
    volumes:
      - ../nats/nats-2.conf:/etc/nats/nats.conf:ro
      - nats-2:/var/lib/nats
  nats-3:
    <<: *nats
    hostname: nats-3
    volumes:
      - ../nats/nats-3.conf:/etc/nats/nats.conf:ro
      - nats-3:/var/lib/nats

  # The checkpoints volume is new and root-owned; the servers run as bandit (10001).
  volume-init:
    image: bandit-server
    user: "0:0"
    entrypoint: ["/bin/sh", "-c", "chown 10001:10001 /var/lib/bandit/checkpoints"]
    volumes:
      - checkpoints:/var/lib/bandit/checkpoints

  bandit-1:
    <<: *replica
    ports: ["127.0.0.1:50051:50051", "127.0.0.1:9091:9090"]
    volumes:
      - bandit-1:/var/lib/bandit
      - checkpoints:/var/lib/bandit/checkpoints
      - ./replica.textproto:/etc/bandit/server.textproto:ro
      - ../k8s/replicated/seed-from-checkpoint.sh:/opt/bandit/seed-from-checkpoint.sh:ro
  bandit-2:
    <<: *replica
    ports: ["127.0.0.1:50052:50051", "127.0.0.1:9092:9090"]
    volumes:
      - bandit-2:/var/lib/bandit
      - checkpoints:/var/lib/bandit/checkpoints
      - ./replica.textproto:/etc/bandit/server.textproto:ro
      - ../k8s/replicated/seed-from-checkpoint.sh:/opt/bandit/seed-from-checkpoint.sh:ro
  bandit-3:
    <<: *replica
    ports: ["127.0.0.1:50053:50051", "127.0.0.1:9093:9090"]
    volumes:
      - bandit-3:/var/lib/bandit
      - checkpoints:/var/lib/bandit/checkpoints
      - ./replica.textproto:/etc/bandit/server.textproto:ro
      - ../k8s/replicated/seed-from-checkpoint.sh:/opt/bandit/seed-from-checkpoint.sh:ro

  # One-shot: `docker compose -f deploy/compose/replicated.yaml run --rm checkpoint`.
  checkpoint:
    image: bandit-server
    profiles: ["tools"]
    entrypoint: ["/bin/bash", "/opt/bandit/take-checkpoint.sh"]
    environment:
      BANDIT_SERVER: bandit-1:50051 # any replica
      CHECKPOINT_ROOT: /var/lib/bandit/checkpoints
      KEEP: "24"
    volumes:
      - checkpoints:/var/lib/bandit/checkpoints
      - ../k8s/replicated/take-checkpoint.sh:/opt/bandit/take-checkpoint.sh:ro
    depends_on: [bandit-1]

volumes:
  nats-1:
  nats-2:
  nats-3:
  bandit-1:
  bandit-2:
  bandit-3:
  checkpoints:
