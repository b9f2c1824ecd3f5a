"""runtime: the Zenoh plumbing every service shares (session and bus, inboxes, health and run control).

It knows the protocol's topics and messages, and nothing of what the twin, agents or cloud compute.
"""
