"""Fast DDS settings for large point clouds: fflogo's XML profile with 4 MB socket buffers, and how to select it."""
from __future__ import annotations

import sys
from collections.abc import Mapping
from pathlib import Path

PROFILE = Path(__file__).with_name("fastdds_large_clouds.xml")
PROFILE_VARS = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")  # Fast DDS 2.x reads either


def profile_env(choice: str, env: Mapping[str, str]) -> dict[str, str]:
    """Variables to set so that Fast DDS loads the chosen profile: 'bundled' (fflogo's, unless env names a profile
    already), 'none' (no profile file: Fast DDS defaults) or the path of an XML profile; ValueError on a missing file."""
    if choice == "bundled":
        return {} if any(v in env for v in PROFILE_VARS) else {PROFILE_VARS[0]: str(PROFILE)}
    if choice == "none":
        return {v: "" for v in PROFILE_VARS}
    path = Path(choice).expanduser()
    if not path.is_file():
        raise ValueError(f"Fast DDS profile {choice!r}: no such file (or 'bundled' / 'none')")
    return {PROFILE_VARS[0]: str(path.resolve()), PROFILE_VARS[1]: ""}


def main() -> int:
    """`python -m fflogo_ros.dds`: print the bundled profile's path (for FASTRTPS_DEFAULT_PROFILES_FILE)."""
    sys.stdout.write(f"{PROFILE}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
