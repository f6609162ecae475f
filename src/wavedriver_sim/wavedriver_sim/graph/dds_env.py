"""DDS settings every WaveDriver process starts with: loopback discovery and the Fast DDS profile.

Both are defaults: a variable the user has set wins.  ``config/fastdds_profile.xml`` shortens Fast
DDS's start-up announcement and heartbeat periods (0.1 s instead of 3 s; the file says why); it changes
no transport and no ROS QoS policy.
"""
from __future__ import annotations

from collections.abc import MutableMapping

from wavedriver_sim.graph.share import share_path

DISCOVERY_RANGE = ("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
FASTDDS_PROFILE_VAR = "FASTRTPS_DEFAULT_PROFILES_FILE"  # the name Fast DDS 2.x (Jazzy's rmw_fastrtps) reads


def apply_defaults(env: MutableMapping[str, str]) -> MutableMapping[str, str]:
    """Set the DDS defaults in ``env`` (os.environ or a child's copy) where unset; returns ``env``."""
    env.setdefault(*DISCOVERY_RANGE)
    if FASTDDS_PROFILE_VAR not in env:  # the ament index lookup only when needed
        env[FASTDDS_PROFILE_VAR] = str(share_path("config", "fastdds_profile.xml"))
    return env
