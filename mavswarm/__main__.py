"""`python -m mavswarm`."""

import sys

try:
    from mavswarm.cli import main
except KeyboardInterrupt:  # Ctrl-C while starting up: no traceback
    sys.exit(130)

if __name__ == "__main__":  # not when multiprocessing's spawn re-imports it in a Dask worker
    sys.exit(main())
