"""``python -m control_core.worker``: the control worker process (see ``control_core.runtime.worker``)."""

from __future__ import annotations

import sys

from control_core.runtime.worker import main

if __name__ == "__main__":
    sys.exit(main())
