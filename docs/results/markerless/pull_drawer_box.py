"""benchmarks/markerless.py with another calibration-routine box for pull_drawer.

    python docs/results/markerless/pull_drawer_box.py none --routine 5 --tasks pull_drawer ...
    python docs/results/markerless/pull_drawer_box.py 0.3,0.5 --routine 5 --tasks pull_drawer ...

The first argument is ``none`` (the routine over the whole workspace, as before
Task.routine_box) or ``XLO,XHI``: a box over y -0.3..0.3 between those base-frame x values (the
task's own is 0.3,0.5); the rest goes to benchmarks/markerless.py.
"""

import runpy
import sys

from anyview.sim.camera import Box
from anyview.sim.tasks import TASKS
from anyview.sim.tasks.common import TABLE_TOP_Z

box = sys.argv.pop(1)
if box == "none":
    TASKS["pull_drawer"].routine_box = None
else:
    xlo, xhi = (float(v) for v in box.split(","))
    TASKS["pull_drawer"].routine_box = Box(lo=(xlo, -0.3, TABLE_TOP_Z), hi=(xhi, 0.3, 0.2))
sys.argv[0] = "benchmarks/markerless.py"
runpy.run_path("benchmarks/markerless.py", run_name="__main__")
