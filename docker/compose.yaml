# A Ray cluster of one head and 2 worker nodes from the bges image, on a private
# Docker network; only the dashboard / job API is published, on the host's loopback.
#
#   export RAY_AUTH_TOKEN="$(python3 -c 'import secrets; print(secrets.token_hex(32))')"
#   docker compose -f docker/compose.yaml up -d --build
#   ray job submit --address http://127.0.0.1:8265 ...     (see docker/README.md)
#   docker compose -f docker/compose.yaml down
#
# Ray's token authentication is on (Ray's default): every node and every client
# (`ray job submit` on the host) needs the same token, passed here as RAY_AUTH_TOKEN.
name: bges

x-ray-node: &ray-node
  image: bges:0.2.0
  build:
    context: ..
    dockerfile: docker/Dockerfile
  init: true # tini as PID 1 reaps the processes Ray leaves behind
  shm_size: 2gb # Ray's object store lives in /dev/shm (Docker's default is 64 MB)
  ulimits:
    nofile: 65536
  environment:
    RAY_AUTH_TOKEN: ${RAY_AUTH_TOKEN:?export RAY_AUTH_TOKEN first (see docker/README.md)}
    RAY_USAGE_STATS_ENABLED: "0"
  networks: [ray]

services:
  # GCS, dashboard / job server and job drivers; 0 CPUs, so no rollout runs here.
  head:
    <<: *ray-node
    hostname: head
    command: >-
      ray start --head --port=6379 --num-cpus=0 --dashboard-host=0.0.0.0
      --disable-usage-stats --block
    ports:
      - "127.0.0.1:8265:8265" # dashboard + job API, this machine only
    volumes:
      - runs:/home/bges/runs # run directories written by the job driver
    healthcheck:
      test: ["CMD", "ray", "status", "--address", "head:6379"]
      interval: 5s
      timeout: 20s
      retries: 12
      start_period: 10s

  # Rollout nodes, 1 CPU each (bges: num_workers = 2, cpus_per_worker = 1).
  worker:
    <<: *ray-node
    command: ray start --address=head:6379 --num-cpus=1 --disable-usage-stats --block
    depends_on:
      head:
        condition: service_healthy
    deploy:
      replicas: 2

networks:
  ray: {}

volumes:
  runs: {}
