"""Ground-side mocap relay: motion-capture system -> swooper ZMQ pose schema.

    python tools/mocap_relay.py --type vicon --host 192.0.2.1 --bodies drone,object \
        --bind tcp://0.0.0.0:5560

Logic and options: swooper_rt/drivers/mocap_relay.py; schema: docs/mocap.md.
"""

from __future__ import annotations

import sys
from pathlib import Path

try:
    from swooper_rt.drivers.mocap_relay import main
except ImportError:
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from swooper_rt.drivers.mocap_relay import main

if __name__ == "__main__":
    sys.exit(main())
