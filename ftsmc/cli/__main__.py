import sys

from ftsmc.cli.main import main

sys.exit(main())
