# syntax=docker/dockerfile:1
#
# bandit-server container image.
#
# Built and run for real with podman (no Docker daemon here): `../shared/tools/container.sh base`,
# then `container.sh build bandit-server` (about 4 minutes of compiling on 2 cores) and
# `container.sh run bandit-server --data_dir=/tmp/d --listen_address=127.0.0.1:50777
# --metrics_port=0` served `banditctl models create` and `choose` (2026-12-16). Every source
# folder of the build must be COPYed below (a new top-level folder needs a line here).
#
# Build from the REPOSITORY ROOT (the context must contain CMakeLists.txt, bandit/, proto/, ...):
#   docker build -f deploy/Dockerfile -t bandit-server .
# Only the source directories are COPYed, so local build-*/ directories never enter the image.
# BuildKit also transfers only what the COPY lines name, so no .dockerignore is needed for them.
#
# Build arguments:
#   BANDIT_AVX2=ON   (default) compiles for x86-64-v3 (AVX2+FMA, any server CPU since ~2015).
#                    Use --build-arg BANDIT_AVX2=OFF for baseline x86-64 hosts; the binary then
#                    runs everywhere but the math is slower. An AVX2 binary dies with SIGILL on
#                    a CPU without AVX2.
#   BANDIT_BUILD_TESTS=OFF (default). ON also builds the GoogleTest suite in the build stage and
#                    runs it with ctest, failing the image build if a test fails.
#
# Run:
#   docker run -d --name bandit -p 50051:50051 -p 9090:9090 \
#     -v bandit-data:/var/lib/bandit --stop-timeout 30 bandit-server
# --stop-timeout 30: on SIGTERM the server drains the learner before exiting; Docker's default
# of 10 s before SIGKILL can cut that short.
# Security: the shipped server.textproto listens on 0.0.0.0 with `allow_insecure: true`
# (plaintext, no tokens). For anything reachable by others mount a tokens file and add
# `--config=/etc/bandit/server.textproto --tokens_file=/run/secrets/tokens` (and/or --tls_cert,
# --tls_key), see deploy/README.md, "Security".

########################################################################## build stage
FROM debian:12 AS build

RUN apt-get update \
 && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends \
      cmake make g++ \
      libeigen3-dev libabsl-dev \
      libgrpc++-dev protobuf-compiler-grpc libprotobuf-dev protobuf-compiler \
      librocksdb-dev nlohmann-json3-dev prometheus-cpp-dev \
      libnats-dev pkg-config \
      libgtest-dev libgmock-dev libbenchmark-dev \
 && rm -rf /var/lib/apt/lists/*

WORKDIR /src
COPY CMakeLists.txt ./
COPY cmake/ cmake/
COPY sanitizers/ sanitizers/
COPY bandit/ bandit/
COPY proto/ proto/
COPY spec/ spec/
COPY storage/ storage/
COPY server/ server/
COPY replay/ replay/
COPY client/ client/
COPY tests/ tests/
COPY fuzz/ fuzz/

ARG BANDIT_AVX2=ON
ARG BANDIT_BUILD_TESTS=OFF
RUN cmake -S /src -B /build -DCMAKE_BUILD_TYPE=Release \
      -DBANDIT_AVX2=${BANDIT_AVX2} \
      -DBANDIT_BUILD_TESTS=${BANDIT_BUILD_TESTS} \
      -DBANDIT_BUILD_BENCH=OFF \
 && if [ "${BANDIT_BUILD_TESTS}" = "ON" ]; then \
      cmake --build /build -j"$(nproc)" \
      && ctest --test-dir /build --output-on-failure -j"$(nproc)"; \
    else \
      cmake --build /build -j"$(nproc)" --target bandit-server banditctl; \
    fi \
 && strip /build/server/bandit-server /build/client/banditctl

########################################################################## runtime stage
FROM debian:12 AS runtime

# Runtime shared libraries only (their dependencies, e.g. libgrpc29, libssl3, libsnappy1v5,
# come with them). No compiler, no headers.
RUN apt-get update \
 && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends \
      libgrpc++1.51 libprotobuf32 librocksdb7.8 libabsl20220623 \
      libprometheus-cpp-core1.0 libprometheus-cpp-pull1.0 \
      libnats3.4 \
 && rm -rf /var/lib/apt/lists/*

# Fixed non-root uid/gid 10001 so volume ownership (and k8s runAsUser/fsGroup) can match it.
RUN groupadd --system --gid 10001 bandit \
 && useradd --system --uid 10001 --gid bandit --home-dir /var/lib/bandit --no-create-home \
      --shell /usr/sbin/nologin bandit \
 && mkdir -p /var/lib/bandit /etc/bandit \
 && chown bandit:bandit /var/lib/bandit \
 && chmod 0750 /var/lib/bandit

COPY --from=build /build/server/bandit-server /usr/local/bin/bandit-server
# banditctl: the operator CLI (models, arms, choose/reward by hand), handy via `docker exec`.
COPY --from=build /build/client/banditctl /usr/local/bin/banditctl
COPY deploy/server.textproto /etc/bandit/server.textproto

# The RocksDB directory. One container per volume: RocksDB locks it (single writer).
VOLUME ["/var/lib/bandit"]
# 50051: gRPC (BanditService, grpc.health.v1.Health, reflection). 9090: /metrics and /healthz.
EXPOSE 50051 9090

USER bandit:bandit
WORKDIR /var/lib/bandit

# /healthz on the metrics port, with bash's /dev/tcp so the image needs no curl. It proves the
# process is up and its metrics thread answers; Kubernetes (deploy/k8s) uses the gRPC health
# service instead. If you change metrics_address's port, change 9090 here too. The start period covers
# opening RocksDB and restoring state, which happens before the ports are bound.
HEALTHCHECK --interval=15s --timeout=3s --start-period=60s --retries=3 \
  CMD ["/bin/bash", "-c", "exec 3<>/dev/tcp/127.0.0.1/9090 && printf 'GET /healthz HTTP/1.0\\r\\n\\r\\n' >&3 && head -n1 <&3 | grep -q ' 200 '"]

STOPSIGNAL SIGTERM
ENTRYPOINT ["/usr/local/bin/bandit-server"]
CMD ["--config=/etc/bandit/server.textproto"]
