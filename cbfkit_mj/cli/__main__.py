"""``python -m cbfkit_mj.cli``: the ``cbfkit-mj`` command."""

import sys

from cbfkit_mj.cli import main

sys.exit(main())
