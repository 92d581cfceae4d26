"""The Zenoh swarm bus: key space, payloads, configs, the SwarmBus session, settings, presence.

Import what you use from the modules (``agent.bus.payloads``, ``agent.bus.session``, ...);
importing this package does not import zenoh.
"""
