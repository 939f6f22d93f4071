"""benchmarks/markerless.py with another depth cap (anyview.markerless.MAX_DEPTH_M, metres).

    python docs/results/markerless/depth_cap.py 5 --routine 5 --view-space paper --episodes 30 --out OUT.json
"""

import runpy
import sys

import anyview.markerless as mk

mk.MAX_DEPTH_M = float(sys.argv.pop(1))
sys.argv[0] = "benchmarks/markerless.py"
runpy.run_path("benchmarks/markerless.py", run_name="__main__")
