"""
Where the package's shipped files are: the source tree's ``config/``, else the installed share.

Standard library only, so that every node (``mujoco_joint``, the oracle that imports nothing of
``ebac_ros.core``, too) finds the presets, the Fast DDS profile and the MJCF the same way.
"""

import os
from pathlib import Path


def config_dir() -> Path:
    """Return the folder of the preset files (source tree, or the installed share folder)."""
    here = Path(__file__).resolve().parent.parent / 'config'
    if here.is_dir():
        return here
    for prefix in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
        candidate = Path(prefix) / 'share' / 'ebac_ros' / 'config'
        if candidate.is_dir():
            return candidate
    return here
