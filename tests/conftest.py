import os
import sys
from pathlib import Path

# Tests run against the source tree (and an installed wheel provides the same modules).
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
os.environ.setdefault("MPLBACKEND", "Agg")

import hydroarc_jax  # noqa: E402,F401  (enables float64 before any test builds arrays)
