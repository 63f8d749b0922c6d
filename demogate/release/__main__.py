import sys

from demogate.release.cli import main

sys.exit(main())
