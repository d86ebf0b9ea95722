"""Drivers: thin asyncio adapters at the hardware edge (see drivers/base.py)."""
