"""Every test run gets its own trained-model cache (never the user's ~/.cache)."""

import os
import tempfile

os.environ.setdefault("PUMPDIAG_CACHE_DIR", tempfile.mkdtemp(prefix="pumpdiag-test-cache-"))
