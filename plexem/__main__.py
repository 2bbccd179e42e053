import sys

from plexem.cli import main

sys.exit(main())
