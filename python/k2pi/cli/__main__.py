import sys

from k2pi.cli import main

sys.exit(main())
