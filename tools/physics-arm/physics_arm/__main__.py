"""`python3 -m physics_arm --help`."""

import sys

from .generate import main

sys.exit(main())
