"""Play a pan task from a browser: a phone's tilt or a Wii Remote over WebHID, recorded as Minari datasets.

    python scripts/serve_teleop.py --task gather --record granular/gather/web

The same as the `granular-serve-teleop` command; see agents/teleop/web/cli.py for the options.
"""

from __future__ import annotations

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from agents.teleop.web.cli import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
