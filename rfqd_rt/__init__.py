"""The RF-QD algorithm, pure and synchronous (numpy, torch), no I/O and no asyncio; and the
bus's messages (:mod:`rfqd_rt.messages`, data only), the language every package above speaks."""
