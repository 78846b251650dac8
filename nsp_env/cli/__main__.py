"""``python -m nsp_env.cli``: the ``nsp-env`` command."""

import sys

from nsp_env.cli import main

sys.exit(main())
