# Runtime environment for `ray job submit` (the job driver and every actor it creates).
#
#   cluster/start-local.sh
#   export RAY_AUTH_TOKEN_PATH=/tmp/bges-cluster/auth_token   # printed by start-local.sh
#   ray job submit --address http://127.0.0.1:8265 \
#       --runtime-env cluster/runtime_env.yaml --working-dir . -- \
#       bges-train --config point --no-progress --out "$PWD/runs/point-cluster"
#
# working_dir: the project folder is zipped, uploaded to the cluster's object store and
# unpacked on every node; the driver runs inside it and it is put on the workers'
# PYTHONPATH, so all nodes run the code of this checkout. The driver's cwd is that
# unpacked copy, so give `bges-train --out` an ABSOLUTE path (a relative one would land in
# Ray's temp folder). `--working-dir` on the command line overrides the value here; paths
# are relative to the folder `ray job submit` runs in.
#
# Dependencies: on the local cluster (cluster/start-local.sh) every node is a process on
# this machine using this machine's virtualenv, where bges and its dependencies are
# installed, so no `pip:` is needed. On a remote cluster either
#   - run the nodes from the project image (docker/Dockerfile, used by cluster/cluster.yaml
#     and docker/compose.yaml): bges and all dependencies are already installed, and
#     working_dir still ships the current code on top; or
#   - let Ray install the package per job into a cached virtualenv on each node, e.g.
#       pip:
#         - "bges @ git+https://github.com/<org>/bges@<commit>"
#     or, from a wheel built with `pip wheel --no-deps .` and uploaded with the job,
#       pip: ["./dist/bges-0.1.0-py3-none-any.whl"]
#     (the nodes need ray[default] of the same version as the client either way).
working_dir: .

# Not uploaded (the upload limit is a few hundred MB; Ray also honours .gitignore).
excludes:
  - .git
  - .venv
  - venv
  - runs
  - results
  - out
  - build
  - dist
  - "*.egg-info"
  - __pycache__
  - .pytest_cache
  - .ruff_cache
  - .benchmarks
  - .ci

env_vars:
  RAY_USAGE_STATS_ENABLED: "0"
  PYTHONUNBUFFERED: "1"
