"""Pictures of a flight's rerun view, rendered headlessly (swooper_rt/telemetry/render.py).

    python tools/render_view.py --fly --out docs/img            # a fresh mission, 4 moments
    python tools/render_view.py FLIGHT.rrd --at grasp --at 7.5  # a recording
    python tools/render_view.py LOGDIR --out pictures/          # a flight log

Needs rerun's viewer with a graphics adapter; without a GPU, Mesa's software Vulkan
(``apt-get install mesa-vulkan-drivers libvulkan1``).
"""

from __future__ import annotations

import sys

from swooper_rt.telemetry.render import main

if __name__ == "__main__":
    sys.exit(main())
