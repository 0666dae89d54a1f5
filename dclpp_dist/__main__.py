import sys

from dclpp_dist.cli import main

sys.exit(main())
