import sys

from demogate.audit.cli import main

sys.exit(main())
