import sys

from alohakit.cli import main

sys.exit(main())
