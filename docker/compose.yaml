# A one-machine demo (docs/DEPLOY.md, "Compose"): the reward server and two
# clients over the compose network. `client` streams a recorded episode of a
# mounted dataset (reds-client score); `live` simulates a MuJoCo episode and
# streams each step as it renders it (reds-mujoco-demo: reward plot, MP4, CSV
# in the `demo-out` volume). Both run once and exit.
#
#   REDS_MODELS=/abs/models REDS_EPISODES=/abs/dataset REDS_MODEL=push REDS_TASK=push \
#     podman-compose -p reds -f docker/compose.yaml up -d        # or: docker compose ... up -d
#   podman logs reds_client_1                                    # the Score stream, step by step
#   podman logs reds_live_1; podman cp reds_live_1:/data/demo-out ./demo-out
#   podman-compose -p reds -f docker/compose.yaml down
#
# The server runs with --insecure: the compose network is private and the
# ports are published on 127.0.0.1 only. For anything shared, use a tokens
# file instead (see the Dockerfile's CMD and docs/DEPLOY.md, "Tokens and TLS").
services:
  server:
    image: ${REDS_IMAGE:-localhost/reds-server:latest}
    build:
      context: ..
      dockerfile: docker/Dockerfile
    command: ["--insecure", "--score_threads=${REDS_SCORE_THREADS:-2}"]
    ports:
      - "127.0.0.1:${REDS_PORT:-50051}:50051"
      - "127.0.0.1:${REDS_METRICS_PORT:-9464}:9464"
    volumes:
      # The model repository (<model>/<version>/, labels.json). Read-only
      # here: make it writable to run Train jobs or change labels over RPC.
      - ${REDS_MODELS:?set REDS_MODELS to a model repository folder}:/models:ro
      - data:/data
    healthcheck:
      test: ["CMD", "reds-client", "health", "--server", "127.0.0.1:50051", "--deadline_ms", "3000"]
      interval: 10s
      timeout: 5s
      retries: 3
      start_period: 60s
    stop_grace_period: 20s

  client:
    image: ${REDS_IMAGE:-localhost/reds-server:latest}
    depends_on:
      - server
    # Waits until the server is SERVING (it listens once its models are
    # loaded; podman-compose ignores depends_on conditions), then streams the
    # episode step by step.
    entrypoint: ["/bin/sh", "-c"]
    command:
      - >-
        for i in $$(seq 1 60); do
        reds-client health --server server:50051 --deadline_ms 2000 >/dev/null 2>&1 && break;
        sleep 1; done;
        reds-client list --server server:50051 &&
        reds-client score --server server:50051 --model "$$REDS_MODEL"
        --episode "/episodes/$$REDS_EPISODE"
    environment:
      REDS_MODEL: ${REDS_MODEL:-push}
      REDS_EPISODE: ${REDS_EPISODE:-ep_000000}
    volumes:
      - ${REDS_EPISODES:?set REDS_EPISODES to a dataset folder}:/episodes:ro
    restart: "no"

  live:
    image: ${REDS_IMAGE:-localhost/reds-server:latest}
    depends_on:
      - server
    entrypoint: ["/bin/sh", "-c"]
    command:
      - >-
        for i in $$(seq 1 60); do
        reds-client health --server server:50051 --deadline_ms 2000 >/dev/null 2>&1 && break;
        sleep 1; done;
        reds-mujoco-demo --server server:50051 --model "$$REDS_MODEL" --task "$$REDS_TASK"
        --policy "$$REDS_POLICY" --seed "$$REDS_SEED" --max_steps "$$REDS_MAX_STEPS" --out /data/demo-out
    environment:
      REDS_MODEL: ${REDS_MODEL:-push}
      REDS_TASK: ${REDS_TASK:-push}
      REDS_POLICY: ${REDS_POLICY:-expert}
      REDS_SEED: ${REDS_SEED:-7}
      REDS_MAX_STEPS: ${REDS_MAX_STEPS:-150}
    volumes:
      - demo-out:/data        # the image's /data belongs to its user (uid 10001)
    restart: "no"

volumes:
  data:
  demo-out:
