import sys

from taskmon.cli import main

sys.exit(main())
