"""Loading the networks loads only what they need."""

import subprocess
import sys


def test_networks_do_not_load_the_eogm_pipeline():
    """``import dpocc.models`` stays clear of ray casting, LiDAR sources and the shards."""
    code = (
        "import sys, dpocc.models; print(sorted(m for m in sys.modules if m.startswith('dpocc')))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout
    loaded = eval(out)
    assert "dpocc.models" in loaded
    assert not [m for m in loaded if m.startswith(("dpocc.eogm", "dpocc.sources", "dpocc.shards"))]
