# Ray cluster-launcher config for a cloud cluster (AWS) running bges.
#
#   pip install "ray[default]==2.61.0" boto3          # same Ray version as the image
#   ray get-auth-token --generate                     # once; `ray up` ships this token
#   ray up cluster/cluster.yaml                       # head + min_workers worker nodes
#   ray dashboard cluster/cluster.yaml &              # ssh tunnel to 127.0.0.1:8265
#   ray job submit --address http://127.0.0.1:8265 \
#       --runtime-env cluster/runtime_env.yaml --working-dir . -- \
#       bges-train --config point --set num_workers=16 --no-progress --out /home/bges/runs/point
#   ray rsync-down cluster/cluster.yaml /home/bges/runs/point runs/   # fetch the run
#   ray down cluster/cluster.yaml
#
# Every node runs the project image (docker/Dockerfile, pushed to a registry you own):
# Python 3.11, ray[default] and bges with all dependencies. setup_commands reinstall bges
# from the checkout synced by file_mounts, and each job's working_dir ships the current
# code on top, so the image only has to be rebuilt when dependencies change.
# Key names follow Ray's schema (ray/autoscaler/ray-schema.json); not tested here (no
# cloud access from the development machines).

cluster_name: bges

# Worker nodes the autoscaler may run in addition to the head node, over all node types.
max_workers: 4
# Add nodes in chunks of upscaling_speed x current nodes; remove idle ones after this long.
upscaling_speed: 1.0
idle_timeout_minutes: 10

# Ray's token authentication on every node. `ray up` copies this machine's token
# (~/.ray/auth_token or RAY_AUTH_TOKEN_PATH) to the nodes; clients need the same token.
auth_mode: token

provider:
  type: aws
  region: us-west-2
  # tried in order when a launch fails
  availability_zone: us-west-2a,us-west-2b
  # terminate (not stop) nodes on scale-down and `ray down`
  cache_stopped_nodes: false

auth:
  # the default AMIs Ray picks (Ubuntu Deep Learning AMIs) log in as ubuntu and have
  # Docker installed; Ray creates a key pair unless ssh_private_key + KeyName are set
  ssh_user: ubuntu
  # ssh_private_key: ~/.ssh/bges.pem

# All commands (setup, ray start) run inside this container on every node.
docker:
  image: ghcr.io/your-org/bges:0.2.0 # docker build -f docker/Dockerfile -t ... . && docker push
  container_name: bges
  pull_before_run: true
  run_options:
    - --ulimit nofile=65536:65536

available_node_types:
  # The head node runs the GCS, dashboard/job server, autoscaler and the job drivers (the
  # bges master actor needs no CPU); it advertises 0 CPUs so no rollout lands on it.
  ray.head.default:
    resources: {"CPU": 0}
    node_config:
      InstanceType: m5.xlarge # 4 vCPU, 16 GiB
      BlockDeviceMappings:
        - DeviceName: /dev/sda1
          Ebs:
            VolumeSize: 100
  # Rollout nodes: 8 vCPUs each, one bges rollout worker per CPU (cpus_per_worker = 1),
  # so num_workers = 8 x worker nodes (16 with min_workers below).
  ray.worker.cpu8:
    min_workers: 2
    max_workers: 4
    resources: {"CPU": 8}
    node_config:
      InstanceType: c5.2xlarge # 8 vCPU, 16 GiB
      BlockDeviceMappings:
        - DeviceName: /dev/sda1
          Ebs:
            VolumeSize: 100
      # Spot workers cost less; bges re-dispatches the rollouts of a lost worker.
      # InstanceMarketOptions:
      #   MarketType: spot

head_node_type: ray.head.default

# The checkout, synced to every node (REMOTE_PATH: LOCAL_PATH, local relative to the
# folder `ray up` runs in).
file_mounts:
  /home/bges/bges-src: .
rsync_exclude:
  - .git
  - .venv
  - runs
  - results
  - "**/__pycache__"
rsync_filter:
  - .gitignore

# Run on the host before the container starts.
initialization_commands: []

# Inside the container, on every node: bges from the synced checkout (its dependencies
# are in the image already).
setup_commands:
  - pip install --no-deps --force-reinstall /home/bges/bges-src

# The autoscaler on the head calls the AWS API.
head_setup_commands:
  - pip install "boto3>=1.26"

worker_setup_commands: []

# The dashboard listens on the head's loopback only; reach it with `ray dashboard`
# (an ssh tunnel). --autoscaling-config is written by `ray up`.
head_start_ray_commands:
  - ray stop
  - >-
    ulimit -n 65536;
    ray start --head --port=6379 --object-manager-port=8076
    --autoscaling-config=~/ray_bootstrap_config.yaml
    --dashboard-host=127.0.0.1 --disable-usage-stats

worker_start_ray_commands:
  - ray stop
  - >-
    ulimit -n 65536;
    ray start --address=$RAY_HEAD_IP:6379 --object-manager-port=8076 --disable-usage-stats
