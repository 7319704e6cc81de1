"""ES on 64 simulated workers (bges-bench scale's setting) at 1 000 and 10 000 perturbations:
the default chunking (16 pair tasks per worker) against four and one task per worker
(``chunk_pairs``), in one call. Prints a JSON line per setting and writes them all to the
file given (default results/scale_chunking.json).

Usage: ``python experiments/scale_chunking.py [OUT.json]``
"""

import dataclasses
import json
import math
import sys

import ray

from workers.bench.scale import _time_master, es_config
from workers.connect import LOOPBACK_NODE_IP

ray.init(
    num_cpus=2,
    include_dashboard=False,
    _node_ip_address=LOOPBACK_NODE_IP,
    log_to_driver=False,
    configure_logging=False,
)
out = []
try:
    for p in (1000, 10000):
        for per_worker in (None, 4, 1):
            cfg = es_config(64, p, 1.0, 2.0)
            if per_worker:
                cfg = dataclasses.replace(cfg, chunk_pairs=math.ceil(p // 2 / (64 * per_worker)))
            row = _time_master(cfg, 2, (p + cfg.eval_episodes) * 64 * 1e-3)
            row.update(num_perturbations=p, chunk_pairs=cfg.chunk_pairs)
            out.append(row)
            keys = ("num_perturbations", "chunk_pairs", "tasks", "iteration_s", "efficiency")
            keys += ("update_s", "dispatch_s", "busy_ideal_s")
            print(json.dumps({k: row[k] for k in keys}), flush=True)
finally:
    ray.shutdown()
path = sys.argv[1] if len(sys.argv) > 1 else "results/scale_chunking.json"
with open(path, "w") as f:
    json.dump(out, f, indent=1)
