"""The signal-processing and estimation cores import none of zenoh, mcap, rerun or serial."""

import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]

# Modules that are edges by design: they wire the bus, files, serial ports or the viewer.
EDGES = {"service", "__main__", "commands", "serialio", "emulator", "hardware", "pg"}

BLOCKER = """
import importlib.abc, sys
BLOCKED = ("zenoh", "mcap", "rerun", "serial")
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ImportError(f"a pure core imported {name}")
sys.meta_path.insert(0, Block())
import importlib
for mod in sys.argv[1:]:
    importlib.import_module(mod)
print("ok", len(sys.argv) - 1)
"""


def _core_modules():
    mods = []
    for stage in ("acquire", "segment", "estimate", "store"):
        for path in sorted((ROOT / "services" / stage).glob("*.py")):
            if path.stem not in EDGES and path.stem != "__init__":
                mods.append(f"services.{stage}.{path.stem}")
    return mods


def test_cores_import_without_bus_recording_viewer_or_serial():
    mods = _core_modules()
    assert any(m.endswith("segment.crossings") for m in mods)
    assert any(m.endswith("estimate.core") for m in mods)
    cp = subprocess.run([sys.executable, "-c", BLOCKER, *mods], capture_output=True, text=True,
                        cwd=ROOT, timeout=120)
    assert cp.returncode == 0, cp.stderr[-2000:]
    assert cp.stdout.strip() == f"ok {len(mods)}"
