"""The RF-QD algorithm: pure and synchronous (numpy, torch), no I/O and no asyncio."""
