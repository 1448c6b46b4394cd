"""The AI-deck link: what travels between the GAP8 and the flight side, and the tools to watch it.

``cpx`` frames packets as the AI-deck firmware does; ``gate_protocol`` encodes and decodes the
gate-detection payload inside them (both sans-IO: bytes in, events out); ``gate_link`` reads
detections off a byte stream on the flight side; ``serial_link`` and ``bytepipe`` are the
transports (pyserial URLs, a pty pair, TCP, an in-memory pipe); ``uart_tools`` sniffs, records
and replays a live link (``gatenav uart``).
"""
