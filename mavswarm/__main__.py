"""`python -m mavswarm`."""

import sys

try:
    from mavswarm.cli import main
except KeyboardInterrupt:  # Ctrl-C while starting up: no traceback
    sys.exit(130)

sys.exit(main())
