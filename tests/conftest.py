import os
import sys
from pathlib import Path

# Tests run against the source tree (and an installed wheel provides the same modules).
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
os.environ.setdefault("MPLBACKEND", "Agg")

import hydroarc_jax  # noqa: E402,F401  (enables float64 before any test builds arrays)


def write_tiny_acceptance(tmp_path):
    """The bundled acceptance spec cut to one held-out scenario of 0.3 s (fast-p2p at 7.5 kg,
    seed 1000, nominal plant): cheap for tuner tests. Its coverage_length criterion fails by
    design, so nothing validates on it except where a test says so. Returns the file path."""
    import json

    from tuning.acceptance import AcceptanceSpec

    doc = AcceptanceSpec.load().to_dict()
    doc["scenarios"] = {"experiments": ["fast-p2p"], "payloads_kg": [7.5], "seeds": [1000],
                        "perturbations": [{}], "duration_s": 0.3}
    path = tmp_path / "acceptance.json"
    path.write_text(json.dumps(doc))
    return path
