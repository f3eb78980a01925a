import sys

from nerfels.cli import main

sys.exit(main())
