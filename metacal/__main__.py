import sys

from metacal.cli import main

sys.exit(main())
