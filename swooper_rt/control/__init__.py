"""Control: policy contract, mission, fallback controller, safety, CTBR -> RC (pure, no I/O)."""
