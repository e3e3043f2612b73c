"""``python -m formation_ros.convoy``: the ``convoy`` runner."""
import sys

from formation_ros.convoy.cli import main

sys.exit(main())
