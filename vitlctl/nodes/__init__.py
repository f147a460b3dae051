"""Nodes: the components of a flight, each with a tick and/or message handlers.

A node never touches a clock or a transport: the runtime (simulated time or
real time) calls ``tick(t, bus)`` at the node's period and ``on_message`` when a
subscribed topic arrives, and the node publishes through the bus it is given.
"""
