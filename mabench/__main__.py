import sys

from mabench.cli import main

sys.exit(main())
