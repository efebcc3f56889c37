import sys

from multiscope.cli import main

sys.exit(main())
