import sys

from gaitcast.cli import main

sys.exit(main())
