import sys

from anyview.cli import main

sys.exit(main())
