"""``python -m walkassist_ros.cli``: the ``walkassist`` command."""

import sys

from walkassist_ros.cli.commands import main

sys.exit(main())
