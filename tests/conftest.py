import atexit
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"

# Ray registers its node on the machine's other interface unless told otherwise; with this set it binds 127.0.0.1.
# Tests send nothing beyond loopback (tests/test_distributed.py asserts the node address).
os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"
# onnxruntime's optimised copies of the shipped models (runtime.optimised_cache_dir) go to a folder of this test
# session, not to the user's ~/.cache; removed when the session ends
if "MUG_CACHE_DIR" not in os.environ:
    os.environ["MUG_CACHE_DIR"] = tempfile.mkdtemp(prefix="mug-test-cache-")
    atexit.register(shutil.rmtree, os.environ["MUG_CACHE_DIR"], True)


@pytest.fixture(scope="session")
def assets():
    from mugcli.body import load_body_assets

    return load_body_assets()


@pytest.fixture
def two_people():
    """A typed-in two-person scene: person 1 is the same pose as person 0, half the size, 400 px to the right."""
    from mugcli.joints import coco17_to_19

    xy17 = np.array([[320, 100], [328, 92], [312, 92], [338, 96], [302, 96], [350, 140], [290, 140], [362, 200],
                     [278, 200], [368, 255], [272, 255], [340, 260], [300, 260], [342, 350], [298, 350], [344, 440],
                     [296, 440]], np.float32)
    xy = np.stack([xy17, (xy17 - [320, 270]) * 0.5 + [720, 300]])
    return coco17_to_19(xy, np.ones((2, 17), np.float32))
