"""Train the Swooper policy; same arguments as ``swooper-rt train`` (docs/training.md).

python tools/train_policy.py --stage both --out DIR
"""

from __future__ import annotations

import sys

from swooper_rt.training.cli import main

if __name__ == "__main__":
    sys.exit(main())
