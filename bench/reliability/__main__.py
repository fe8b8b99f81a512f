import sys

from ..cli_reliability import main

sys.exit(main())
