# REDS-as-a-service: the reward server (reds-server), the command-line client
# (reds-client), the model CLI (reds) and the live MuJoCo client
# (reds-mujoco-demo) on Debian 12. docs/DEPLOY.md explains how to build it,
# run it, mount models and tokens, and deploy it.
#
# Build from the project root (a normal Dockerfile: online it pulls
# debian:bookworm-slim and uses Debian's mirrors):
#   docker build -f docker/Dockerfile -t reds-server .
#   podman build --format docker -f docker/Dockerfile -t reds-server .
#       (--format docker keeps the HEALTHCHECK; OCI images drop it)
# Offline with Podman and a locally made base image: docker/test-image.sh.
#
# Run the server (a tokens file is required unless --insecure is given instead):
#   docker run -p 50051:50051 -p 9464:9464 -v $PWD/models:/models:ro \
#     -v $PWD/tokens.txt:/run/secrets/reds-tokens:ro reds-server

# ---------------------------------------------------------------------------
# Build stage: the same packages as CI (scripts/install-deps.sh), then only the
# shipped executables (no tests, no benchmarks).
FROM debian:bookworm-slim AS build
ENV DEBIAN_FRONTEND=noninteractive
WORKDIR /src
# Packages first, so a source change does not reinstall them.
COPY scripts/install-deps.sh scripts/install-deps.sh
RUN bash scripts/install-deps.sh && apt-get clean && rm -rf /var/lib/apt/lists/*
COPY CMakeLists.txt ./
COPY proto proto
COPY model model
COPY sim sim
COPY server server
COPY client client
ARG BUILD_TYPE=RelWithDebInfo
# Parallel compile jobs; empty = every core. Each LibTorch translation unit
# needs about 1 GB of memory: lower it on a small builder.
ARG JOBS=
# The ccache cache mount only speeds up rebuilds (BuildKit and Podman).
RUN --mount=type=cache,target=/root/.cache/ccache,id=reds-ccache \
    cmake -S . -B /build -G Ninja -DCMAKE_BUILD_TYPE="$BUILD_TYPE" \
      -DREDS_BUILD_TESTS=OFF -DREDS_BUILD_BENCHMARKS=OFF -DREDS_BUILD_PYTHON_CLIENT=OFF \
 && ninja -C /build -j "${JOBS:-$(nproc)}" reds-server reds-client reds reds-mujoco-demo \
 && mkdir -p /out \
 && cp /build/server/reds-server /build/client/reds-client /build/model/reds \
       /build/client/reds-mujoco-demo /out/ \
 && strip --strip-debug /out/*

# ---------------------------------------------------------------------------
# Runtime stage: the shared libraries the executables link (readelf -d NEEDED,
# mapped with dpkg -S; apt brings their own dependencies), what they load at
# run time (OpenBLAS as the BLAS behind LibTorch: Debian's reference BLAS is
# about 15x slower; Mesa's EGL and software rasteriser for MuJoCo's headless
# rendering), and CA certificates for clients that use --tls with the system
# roots. Only reds-mujoco-demo needs libmujoco2.2.2, libegl1, libegl-mesa0,
# libgl1-mesa-dri and libopencv-videoio406 (its MP4).
FROM debian:bookworm-slim
ENV DEBIAN_FRONTEND=noninteractive
RUN apt-get update -q \
 && apt-get install -y -q --no-install-recommends \
      libabsl20220623 \
      libcpp-httplib0.11 \
      libgoogle-glog0v6 \
      libgrpc++1.51 \
      libgrpc29 \
      libopenblas0-openmp \
      libopencv-core406 \
      libopencv-imgcodecs406 \
      libopencv-imgproc406 \
      libprotobuf32 \
      libssl3 \
      libtorch1.13 \
      ca-certificates \
      libmujoco2.2.2 \
      libegl1 \
      libegl-mesa0 \
      libgl1-mesa-dri \
      libopencv-videoio406 \
 && apt-get clean && rm -rf /var/lib/apt/lists/*

COPY --from=build /out/reds-server /out/reds-client /out/reds /out/reds-mujoco-demo \
     /usr/local/bin/

# A fixed non-root user (uid/gid 10001), so mounted folders and Kubernetes'
# runAsUser / fsGroup can match it.
RUN groupadd --system --gid 10001 reds \
 && useradd --system --uid 10001 --gid reds --home-dir /data --no-create-home \
      --shell /usr/sbin/nologin reds \
 && mkdir -p /models /data \
 && chown reds:reds /models /data
USER 10001:10001
WORKDIR /data

# /models: the model repository (<model>/<version>/ artefact folders,
# labels.json); read-only is enough for scoring, Train jobs and label changes
# write into it. /data: uploaded datasets and job records (--data_root).
VOLUME ["/models", "/data"]
# gRPC (reds.v1 and grpc.health.v1) and Prometheus /metrics + /healthz.
EXPOSE 50051 9464

# Serving means grpc.health.v1 reports SERVING (NOT_SERVING while draining).
# The health service needs no token, so this works with --tokens too.
HEALTHCHECK --interval=10s --timeout=5s --start-period=60s --retries=3 \
  CMD ["reds-client", "health", "--server", "127.0.0.1:50051", "--deadline_ms", "3000"]

# Scoring threads default to every core the process sees (the host's, not the
# container's CPU limit): give --score_threads N to match the CPUs it gets.
STOPSIGNAL SIGTERM
ENTRYPOINT ["reds-server", "--repository=/models", "--data_root=/data", \
            "--address=0.0.0.0:50051", "--metrics_address=0.0.0.0:9464"]
# Default: access tokens from a mounted secret. Replace the command to change
# it, e.g. `--insecure` on a private network (docker/compose.yaml), or
# `--tokens=/run/secrets/reds-tokens --tls_cert=... --tls_key=...`.
CMD ["--tokens=/run/secrets/reds-tokens"]
