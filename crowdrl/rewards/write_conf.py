"""Regenerate the Hydra reward group ``conf/reward/*.yaml`` from `crowdrl.rewards.PRESETS`.

``python -m crowdrl.rewards.write_conf [DIR]`` (default: the repository's ``conf/reward``);
tests/test_config.py checks that the files and the presets agree.
"""

from __future__ import annotations

import sys
from pathlib import Path

from crowdrl.rewards.presets import write_preset_yamls

CONF_REWARD = Path(__file__).resolve().parents[2] / "conf" / "reward"

if __name__ == "__main__":
    for written in write_preset_yamls(Path(sys.argv[1]) if len(sys.argv) > 1 else CONF_REWARD):
        print(written)
