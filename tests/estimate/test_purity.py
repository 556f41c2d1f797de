import subprocess
import sys

CODE = """
import sys
for name in ("zenoh", "mcap", "rerun", "serial"):
    sys.modules[name] = None  # any import of these now raises ImportError
import services.estimate.core as core
import services.estimate.training
import numpy as np
x = 600 + 20 * np.sin(np.arange(150) / 10.0)
assert core.estimate(x, 100.0, "harmonic").weight_kg is not None
bad = [m for m in sys.modules if m.split(".")[0] in ("services", "shared")
       and not m.startswith("services.estimate") and m not in ("services", "shared")]
assert not bad, bad
print("pure")
"""


def test_estimate_core_imports_no_io_library_and_no_other_service():
    out = subprocess.run(
        [sys.executable, "-c", CODE], capture_output=True, text=True, timeout=120, check=False
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "pure"
