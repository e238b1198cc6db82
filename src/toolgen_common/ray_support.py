"""Starting Ray for the long jobs that can run on it (demonstrations, evaluation)."""

from __future__ import annotations

import os


def start_ray(address: str, num_cpus: int):
    """ray, initialised: `address` "local" starts a private Ray on 127.0.0.1 with `num_cpus` CPUs for this run
    (no dashboard, no usage statistics); otherwise it joins the cluster at HOST:PORT."""
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    import ray

    if address == "local":
        ray.init(num_cpus=num_cpus, include_dashboard=False, _node_ip_address="127.0.0.1", log_to_driver=False)
    else:
        ray.init(address=address, log_to_driver=False)
    return ray
