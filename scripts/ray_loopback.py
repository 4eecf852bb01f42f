"""`ray` (its command line: `ray start ...`, `ray status ...`) kept on 127.0.0.1, for a stand-in
cluster of several nodes on one machine (scripts/ray_two_nodes.sh).

    python scripts/ray_loopback.py start --head --port=6390 --num-cpus=1 --block

Ray replaces a loopback --node-ip-address with the machine's routable address, and refuses
a second node when told to stay local (RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0, which
agents.rllib.use_loopback_only sets). Here the node's own processes inherit that variable
(so they stay on 127.0.0.1), while this process allows the second node and reports
127.0.0.1 as its address.
"""

from __future__ import annotations

import os
import sys


def main() -> None:
    os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"  # for the processes this node starts
    from ray._private import ray_constants, services
    from ray.scripts.scripts import main as ray_main

    ray_constants.ENABLE_RAY_CLUSTER = True  # this process may start a worker node
    services.get_node_ip_address = lambda address=None: "127.0.0.1"
    services.resolve_ip_for_localhost = lambda host: host
    sys.argv[0] = "ray"
    ray_main()


if __name__ == "__main__":
    main()
