import sys

from resloco.cli import main

sys.exit(main())
