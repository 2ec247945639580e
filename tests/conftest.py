"""Every test run gets its own trained-model cache (never the user's ~/.cache), removed when
the session ends."""

import os
import shutil
import tempfile

#: The cache folder this session made (None: the environment named one, which is left alone).
_OWN_CACHE = None
if "PUMPDIAG_CACHE_DIR" not in os.environ:
    _OWN_CACHE = tempfile.mkdtemp(prefix="pumpdiag-test-cache-")
    os.environ["PUMPDIAG_CACHE_DIR"] = _OWN_CACHE


def pytest_unconfigure(config):
    if _OWN_CACHE is not None:
        shutil.rmtree(_OWN_CACHE, ignore_errors=True)
