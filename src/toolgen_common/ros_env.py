"""ROS 2 environment defaults: DDS discovery on loopback and a free, per-run ROS_DOMAIN_ID.

Default Fast DDS discovery multicasts on every interface. On this project's machines that traffic must
stay on loopback, so the launcher, the tests and CI set ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST unless
the user already chose a range. A real robot network overrides it explicitly, e.g.
ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET ROS_DOMAIN_ID=7 toolgen launch robot.

A domain ID is "free" when no other toolgen process on this machine holds its lock file; locks are
flock()s, so they vanish with the process that held them (no stale locks after a crash).
"""

from __future__ import annotations

import fcntl
import os
import random
import tempfile
from pathlib import Path

# Fast DDS maps domain IDs to UDP ports 7400 + 250 * id; ids above 101 collide with ephemeral ports
# on Linux. Domain 0 is everybody's default, so it is never handed out automatically.
AUTO_DOMAIN_RANGE = range(1, 101)
LOCK_DIR = Path(tempfile.gettempdir()) / "toolgen-ros-domains"


class DomainLease:
    """Holds an exclusive lock on one ROS_DOMAIN_ID until `release()` (or process exit)."""

    def __init__(self, domain_id: int, lock_file):
        self.domain_id = domain_id
        self._lock_file = lock_file

    def release(self) -> None:
        if self._lock_file is not None:
            self._lock_file.close()
            self._lock_file = None

    def __enter__(self) -> DomainLease:
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def lease_free_domain(rng: random.Random | None = None) -> DomainLease:
    """Lock and return a domain ID no other toolgen process on this machine is using."""
    LOCK_DIR.mkdir(parents=True, exist_ok=True)
    candidates = list(AUTO_DOMAIN_RANGE)
    (rng or random.Random()).shuffle(candidates)
    for domain_id in candidates:
        lock_file = open(LOCK_DIR / f"{domain_id}.lock", "w")  # held open for the lease
        try:
            fcntl.flock(lock_file, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            lock_file.close()
            continue
        return DomainLease(domain_id, lock_file)
    raise RuntimeError(f"no free ROS_DOMAIN_ID in {AUTO_DOMAIN_RANGE}: all are locked in {LOCK_DIR}")


def localhost_ros_env(environ: dict[str, str] | None = None) -> tuple[dict[str, str], DomainLease | None]:
    """Return a copy of `environ` with loopback discovery and a domain ID set where the user set none.

    The returned lease (None if the user fixed ROS_DOMAIN_ID) must be kept alive as long as the
    processes using the domain run.
    """
    env = dict(os.environ if environ is None else environ)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    lease = None
    if not env.get("ROS_DOMAIN_ID"):
        lease = lease_free_domain()
        env["ROS_DOMAIN_ID"] = str(lease.domain_id)
    return env, lease
