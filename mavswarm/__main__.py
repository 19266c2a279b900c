"""`python -m mavswarm`."""

import sys

from mavswarm.cli import main

if __name__ == "__main__":  # not when multiprocessing's spawn re-imports it in a Dask worker
    sys.exit(main())
